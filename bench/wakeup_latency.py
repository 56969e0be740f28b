"""Platform check, like rt-tests' cyclictest: how late does a SCHED_FIFO thread wake from a 1 ms sleep?

Runs one process per CPU (pinned), each sleeping 1 ms at a time for ``--seconds`` and recording
how late every wake-up is. No Python work competes, so wake-ups late by tens of milliseconds
come from the platform (hypervisor steal, host contention), not from this project's code: the
control loop cannot keep a deadline the platform does not let it run for. Prints per-CPU
p50/p99/max, the count of wake-ups late by more than 5 and 16.7 ms, and the steal time the
kernel reported over the run (/proc/stat). With ``--stalls-out`` every wake-up later than
``--threshold-ms`` is also appended there as it happens (``cpu  start_monotonic_s  late_s``;
CLOCK_MONOTONIC is system-wide), so ``bench/server_loop.py --platform-check`` can tell which of
its late ticks coincided with a platform stall.

    .venv/bin/python bench/wakeup_latency.py --seconds 60
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import time

import numpy as np


def _measure(
    cpu: int, seconds: float, priority: int, stalls_out: str | None = None, threshold_s: float = 0.005
) -> tuple[int, list[float], bool]:
    os.sched_setaffinity(0, {cpu})
    fifo = True
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError):
        fifo = False
    late: list[float] = []
    stalls = open(stalls_out, "a", buffering=1) if stalls_out else None  # noqa: SIM115 - line-buffered log
    end = time.monotonic() + seconds
    while (now := time.monotonic()) < end:
        target = now + 0.001
        time.sleep(0.001)
        late.append(time.monotonic() - target)
        if stalls is not None and late[-1] > threshold_s:
            stalls.write(f"{cpu} {target:.6f} {late[-1]:.6f}\n")
    if stalls is not None:
        stalls.close()
    return cpu, late, fifo


def _steal_jiffies() -> int:
    with open("/proc/stat") as stat:
        fields = stat.readline().split()
    return int(fields[8]) if len(fields) > 8 else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--priority", type=int, default=20)
    parser.add_argument("--stalls-out", default=None, help="append wake-ups later than the threshold here")
    parser.add_argument("--threshold-ms", type=float, default=5.0)
    args = parser.parse_args()
    cpus = sorted(os.sched_getaffinity(0))
    steal_before = _steal_jiffies()
    with multiprocessing.Pool(len(cpus)) as pool:
        results = pool.starmap(
            _measure,
            [(cpu, args.seconds, args.priority, args.stalls_out, args.threshold_ms / 1000) for cpu in cpus],
        )
    steal_ms = (_steal_jiffies() - steal_before) * 1000.0 / os.sysconf("SC_CLK_TCK")
    for cpu, late, fifo in results:
        ms = np.array(late) * 1000.0
        print(
            f"cpu {cpu} ({'SCHED_FIFO' if fifo else 'SCHED_OTHER'}): {len(ms)} wake-ups, late ms "
            f"p50 {np.percentile(ms, 50):.3f}  p99 {np.percentile(ms, 99):.3f}  max {ms.max():.1f}; "
            f"> 5 ms: {(ms > 5).sum()}, > 16.7 ms: {(ms > 1000 / 60).sum()}"
        )
    print(f"steal time reported by the kernel during the run: {steal_ms:.0f} ms (all CPUs)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
