"""Control-loop timing with the MuJoCo adapter, the real policy worker and one operator at 60 Hz.

Runs the whole service as ``blendagger serve`` would (uvicorn + station in this process, the
worker in its own process, the operator client in a third process streaming ``OperatorInput``
at 60 Hz over the websocket), records ``--ticks`` ticks in episodes of ``--episode-ticks``, and
prints: loop lateness p50/p99/max, ticks late by more than half a period, overruns, operator
input-to-command latency p50/p99 (server receive -> ``adapter.command``), and the number of
episode ticks without a policy action.

    .venv/bin/python bench/server_loop.py --ticks 10000

Without ``--checkpoint`` a ``cpu-small`` checkpoint is trained first from two scripted demos
for 30 steps (inference cost does not depend on training length).
"""

from __future__ import annotations

import argparse
import faulthandler
import gc
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.cli.commands import WORKER_NICENESS
from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_episode
from server.station.loop_types import TickObserver, TickStats

_OPERATOR = textwrap.dedent(
    """
    import math, sys, threading, time
    from websockets.sync.client import connect
    from server.core.protocol import OperatorAction, OperatorCommand, OperatorInput, encode
    url, rate_hz, duration_s = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
    with connect(url, max_size=2**20) as ws:
        threading.Thread(target=lambda: [None for _ in ws], daemon=True).start()  # drain snapshots
        ws.send(encode(OperatorCommand(OperatorAction.CLAIM)))
        start = time.monotonic()
        seq = 0
        while time.monotonic() - start < duration_s:
            t = time.monotonic() - start
            on = (t % 6.0) < 3.0  # 3 s intervening, 3 s hands off (zero input), repeat
            a = 0.6 * math.sin(t) if on else 0.0
            ws.send(encode(OperatorInput(seq=seq, twist=(a, -a, 0.5 * a, 0.0, 0.0, 0.0),
                                         client_time_ms=time.time() * 1000.0)))
            seq += 1
            time.sleep(max(0.0, start + seq / rate_hz - time.monotonic()))
    """
)


@dataclass(frozen=True, slots=True)
class KernelSample:
    """What the kernel says at the end of a tick's work, read from the loop thread itself.

    ``run_delay_ns``: the loop thread's total time spent runnable but waiting for a CPU
    (/proc/thread-self/schedstat); ``steal_ms``: per-CPU time the hypervisor ran something else
    on that vCPU (/proc/stat, 10 ms resolution); ``cpu``: where the loop thread last ran.
    """

    run_delay_ns: int
    steal_ms: tuple[float, ...]
    cpu: int


class KernelView:
    """Cheap re-reads of procfs files kept open (pread at offset 0 regenerates them)."""

    def __init__(self) -> None:
        self._fds: dict[str, int] = {}
        self._ms_per_jiffy = 1000.0 / os.sysconf("SC_CLK_TCK")

    def _read(self, path: str) -> str:
        fd = self._fds.get(path)
        if fd is None:
            fd = self._fds[path] = os.open(path, os.O_RDONLY)
        return os.pread(fd, 1 << 16, 0).decode()

    def sample(self) -> KernelSample | None:
        try:
            run_delay_ns = int(self._read("/proc/thread-self/schedstat").split()[1])
            cpu = int(self._read("/proc/thread-self/stat").rsplit(")", 1)[1].split()[36])
            steal = tuple(
                int(line.split()[8]) * self._ms_per_jiffy
                for line in self._read("/proc/stat").splitlines()
                if line.startswith("cpu") and line[3:4].isdigit()
            )
        except (OSError, IndexError, ValueError):  # not Linux, or no schedstats
            return None
        return KernelSample(run_delay_ns, steal, cpu)


class Collector:
    """Wraps the app's metrics observer and keeps every tick's stats (appends only)."""

    def __init__(self, inner: TickObserver, watchdog: tuple[float, Any] | None = None) -> None:
        self.inner = inner
        self.stats: list[TickStats] = []
        self.ended_at: list[float] = []  # monotonic time each tick's stats arrived
        self.kernel: list[KernelSample | None] = []
        self._kernel_view = KernelView()  # its files are opened by the loop thread, on first tick
        self.watchdog = watchdog

    def on_tick(self, stats: TickStats) -> None:
        self.inner.on_tick(stats)
        self.stats.append(stats)
        self.ended_at.append(time.monotonic())
        self.kernel.append(self._kernel_view.sample())
        if self.watchdog is not None:
            # faulthandler's watchdog is a C thread that needs no GIL: if the loop does not
            # report its next tick in time, every thread's stack is dumped while it is stalled.
            faulthandler.dump_traceback_later(self.watchdog[0], file=self.watchdog[1])


class GcPauses:
    """Every garbage collection in this process: (monotonic start, seconds, generation)."""

    def __init__(self) -> None:
        self.pauses: list[tuple[float, float, int]] = []
        self._start = 0.0
        gc.callbacks.append(self._callback)

    def _callback(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._start = time.monotonic()
        else:
            self.pauses.append((self._start, time.monotonic() - self._start, info["generation"]))

    def report(self, since: float) -> None:
        pauses = [p for p in self.pauses if p[0] >= since]
        for generation in (0, 1, 2):
            ms = [d * 1000.0 for _, d, g in pauses if g == generation]
            if ms:
                print(f"gc generation {generation}: {len(ms)} collections, max {max(ms):.2f} ms")


def _read_stalls(path: Path) -> list[tuple[int, float, float]]:
    """``bench/wakeup_latency.py --stalls-out`` lines: (cpu, start monotonic s, late s)."""
    if not path.exists():
        return []
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    return [(int(c), float(t), float(d)) for c, t, d in rows]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def wait_port(port: int, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.2)
    raise SystemExit(f"nothing listens on port {port}")


def blendagger() -> list[str]:
    exe = shutil.which("blendagger")
    return [exe] if exe else [sys.executable, "-m", "server.cli.main"]


def train_checkpoint(root: Path) -> Path:
    from robot_adapters.expert_registry import make_expert
    from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
    from server.station.settings import BrokerConfig, LoopConfig, StationConfig
    from server.station.station import Station

    adapter = MujocoAdapter(MujocoConfig(task="lift"))
    adapter.connect()
    config = StationConfig(
        loop=LoopConfig(realtime=False),
        broker=BrokerConfig(synchronous=True, replan_every=1),
        recorder_dir=root / "demos",
    )
    with Station(config, adapter, make_expert(adapter)) as station:
        for i in range(2):
            station.run_episode(
                episode_id=f"demo-{i}",
                task="lift",
                seed=i,
                source=EpisodeSource.DEMO,
                metadata={},
                max_ticks=200,
            )
    out = root / "ckpt"
    subprocess.run(
        [
            *blendagger(),
            "train",
            "--data-dirs",
            str(root / "demos"),
            "--output-dir",
            str(out),
            "--preset",
            "cpu-small",
            "--num-steps",
            "30",
            "--no-progress",
        ],
        check=True,
        capture_output=True,
    )
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=10_000)
    parser.add_argument("--episode-ticks", type=int, default=1000)
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument("--input-hz", type=float, default=60.0)
    parser.add_argument("--worker-threads", type=int, default=2)
    parser.add_argument(
        "--worker-nice", type=int, default=WORKER_NICENESS, help="worker niceness (blendagger up's default)"
    )
    parser.add_argument(
        "--rt-priority", type=int, default=None, help="SCHED_FIFO priority of the loop thread"
    )
    parser.add_argument(
        "--no-freeze-gc", action="store_true", help="leave the heap unfrozen (LoopConfig.freeze_gc=False)"
    )
    parser.add_argument(
        "--watchdog-file",
        type=Path,
        default=None,
        help="dump every thread's stack here whenever a tick ends more than half a period late",
    )
    parser.add_argument(
        "--platform-check",
        action="store_true",
        help=(
            "run bench/wakeup_latency.py beside the loop (one SCHED_FIFO sleeper per CPU, above the "
            "loop's priority) and say which late ticks coincided with a platform stall"
        ),
    )
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    import uvicorn

    from policy_worker.client import RemotePolicy
    from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
    from server.lab.app import create_app
    from server.station.settings import LoopConfig, ServerSettings, StationConfig
    from server.station.station import Station

    root = Path(tempfile.mkdtemp(prefix="bench-server-loop-"))
    checkpoint = args.checkpoint or train_checkpoint(root)
    worker_port, port = free_port(), free_port()
    worker = subprocess.Popen(
        [
            *blendagger(),
            "worker",
            "--checkpoint",
            str(checkpoint),
            "--port",
            str(worker_port),
            "--infer-threads",
            str(args.worker_threads),
            "--nice",
            str(args.worker_nice),
            "--allow-unauthenticated",  # loopback only; the worker requires a key otherwise
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    operator: subprocess.Popen[bytes] | None = None
    checker: subprocess.Popen[bytes] | None = None
    server: uvicorn.Server | None = None
    try:
        wait_port(worker_port)
        sys.setswitchinterval(0.001)  # as blendagger serve does
        collectors: list[Collector] = []
        stations: list[Station] = []

        watchdog = None
        if args.watchdog_file is not None:
            watchdog = (1.5 / 30.0, args.watchdog_file.open("w"))  # next tick not done 1.5 periods on

        def factory(observer: TickObserver) -> Station:
            collector = Collector(observer, watchdog)
            collectors.append(collector)
            horizon = args.episode_ticks + 100
            station = Station(
                StationConfig(
                    recorder_dir=root / "episodes",
                    loop=LoopConfig(realtime_priority=args.rt_priority, freeze_gc=not args.no_freeze_gc),
                ),
                MujocoAdapter(MujocoConfig(task="lift", horizon_steps=horizon)),
                RemotePolicy(f"ws://127.0.0.1:{worker_port}", timeout_s=2.0),
                observer=collector,
            )
            stations.append(station)
            return station

        settings = ServerSettings(port=port, var_dir=root, staff_token="bench-staff-token-0123456789")
        app = create_app(settings, factory)
        server = uvicorn.Server(
            uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", ws_max_size=64 * 1024)
        )
        threading.Thread(target=server.run, daemon=True).start()
        while not stations or getattr(app.state, "station", None) is None:
            time.sleep(0.1)
        station = stations[0]
        token = app.state.auth.create_operator_session("station-1", ttl_s=3600, label="bench").token
        n_episodes = -(-args.ticks // args.episode_ticks)
        duration_s = n_episodes * (args.episode_ticks / 30.0 + 5.0) + 10.0
        operator = subprocess.Popen(
            [
                sys.executable,
                "-c",
                _OPERATOR,
                f"ws://127.0.0.1:{port}/ws/operator?token={token}",
                str(args.input_hz),
                str(duration_s),
            ],
            env=dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1])),
        )
        while station.sessions.controller_id() is None:
            time.sleep(0.05)
        collector = collectors[0]
        stalls_path = root / "platform-stalls.txt"
        if args.platform_check:
            checker = subprocess.Popen(
                [
                    sys.executable,
                    str(Path(__file__).with_name("wakeup_latency.py")),
                    "--seconds",
                    str(duration_s),
                    "--priority",
                    str((args.rt_priority or 0) + 1 if args.rt_priority else 1),
                    "--stalls-out",
                    str(stalls_path),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,  # terminated mid-run: its pool's broken pipes are noise
            )
        gc_pauses = GcPauses()
        measure_from = time.monotonic()
        episode_stats: list[TickStats] = []
        episode_ends: list[float] = []
        episode_kernel: list[KernelSample | None] = []
        paths = []
        for i in range(n_episodes):
            station.start_episode(
                episode_id=f"bench-{i}", task="lift", seed=i, source=EpisodeSource.COLLECTION, metadata={}
            )
            begin = len(collector.stats)
            while station.snapshot().episode_tick < args.episode_ticks and station.episode_running:
                time.sleep(0.05)
            summary = station.stop_episode()
            paths.append(summary.path)
            kept = (collector.stats[begin:], collector.ended_at[begin:], collector.kernel[begin:])
            ticks = list(zip(*kept, strict=False))
            episode_stats += [s for s, _, _ in ticks if s.in_episode]
            episode_ends += [t for s, t, _ in ticks if s.in_episode]
            episode_kernel += [k for s, _, k in ticks if s.in_episode]
            print(
                f"episode {i}: {summary.n_ticks} ticks, {summary.policy_unavailable_ticks} without policy",
                flush=True,
            )
        station.sync_recorder()
    finally:
        if checker is not None:
            checker.terminate()
        if operator is not None:
            operator.terminate()
        if server is not None:
            server.should_exit = True
            time.sleep(1.5)
        worker.terminate()
        worker.wait(timeout=10)

    stalls = _read_stalls(root / "platform-stalls.txt") if args.platform_check else None
    report(args, paths, episode_stats, episode_ends, episode_kernel, gc_pauses, measure_from, stalls)
    shutil.rmtree(root, ignore_errors=True)
    return 0


def describe_work(stats: list[TickStats], i: int, median_cpu_s: float) -> str:
    if i < 0:
        return "none"
    s, u = stats[i], stats[i].work_usage
    return (
        f"work {s.work_s * 1000:.1f} ms (cpu {u.cpu_s * 1000:.1f} = "
        f"{u.cpu_s / median_cpu_s:.1f}x the median, off-cpu {s.off_cpu_s * 1000:.1f}, "
        f"switches {u.voluntary_switches} voluntary / {u.involuntary_switches} involuntary, "
        f"page faults {u.page_faults})"
    )


def _kernel_deltas(kernel: list[KernelSample | None], i: int) -> tuple[float, float, int] | None:
    """Run-queue wait since the previous tick's end, and steal since two ticks ago (ms)."""
    if i < 2 or kernel[i] is None or kernel[i - 1] is None or kernel[i - 2] is None:
        return None
    now, prev, prev2 = kernel[i], kernel[i - 1], kernel[i - 2]
    assert now is not None and prev is not None and prev2 is not None
    run_delay_ms = (now.run_delay_ns - prev.run_delay_ns) / 1e6
    steal_ms = sum(a - b for a, b in zip(now.steal_ms, prev2.steal_ms, strict=False))
    return run_delay_ms, steal_ms, now.cpu


def describe_kernel(kernel: list[KernelSample | None], i: int) -> str:
    deltas = _kernel_deltas(kernel, i)
    if deltas is None:
        return "kernel counters: n/a"
    run_delay_ms, steal_ms, cpu = deltas
    return f"run-queue wait {run_delay_ms:.1f} ms, steal (all vCPUs) {steal_ms:.0f} ms, on cpu {cpu}"


def long_work_cause(stats: TickStats, run_queue_wait_s: float | None, median_cpu_s: float) -> str:
    """Why one tick's work took long; ``run_queue_wait_s`` over the cycle that contains it."""
    u = stats.work_usage
    if u.cpu_s >= stats.off_cpu_s:
        if u.cpu_s > 3 * median_cpu_s:
            return "previous tick's work ran long on CPU, over 3x the median tick's CPU (host slower)"
        return "previous tick's work ran long on CPU"
    if run_queue_wait_s is not None and run_queue_wait_s >= stats.off_cpu_s / 2:
        return "previous tick waited in this kernel's run queue (another task on its CPU)"
    if u.voluntary_switches:
        return "previous tick off CPU, not queued: blocked (lock / GIL / I/O) or its vCPU descheduled"
    return "previous tick's vCPU not running (hypervisor)"


def _run_queue_wait_s(kernel: list[KernelSample | None], i: int) -> float | None:
    deltas = _kernel_deltas(kernel, i)
    return None if deltas is None else deltas[0] / 1000.0


def late_tick_cause(
    stats: list[TickStats],
    kernel: list[KernelSample | None],
    i: int,
    period_s: float,
    median_cpu_s: float,
    depth: int = 0,
) -> str:
    """Why tick ``i`` started late, from the previous tick's usage and the kernel's counters.

    Either the previous tick finished past this tick's deadline, by at least half of this tick's
    lateness (its own work was long, or it started late itself and the delay carried over), or
    the wake-up was late. For long work: CPU time well over the median tick's is the same code
    running slower (the host); off-CPU time is split by the kernel's run-queue wait (this kernel
    ran something else there) and, when not queued, by voluntary switches (a block, or a vCPU
    descheduled while the thread waited; the two cannot be told apart from inside the guest)
    or none (the vCPU not running). Involuntary switches are not used: ``--platform-check``'s
    sleepers, above the loop's priority, cause about one per millisecond of work by design.
    For a late wake-up: run-queue wait means this kernel; none means the timer fired late.
    """
    now = stats[i]
    if i > 0 and depth < 5:
        prev = stats[i - 1]
        # how far past this tick's deadline the previous tick finished
        prev_end_s = max(0.0, prev.lateness_s) + prev.work_s - period_s * (1 + now.missed_ticks)
        if prev_end_s >= now.lateness_s / 2:
            if prev.work_s > period_s / 2:
                return long_work_cause(prev, _run_queue_wait_s(kernel, i - 1), median_cpu_s)
            earlier = late_tick_cause(stats, kernel, i - 1, period_s, median_cpu_s, depth + 1)
            return earlier if earlier.endswith("(carried over)") else f"{earlier} (carried over)"
    wait_s = _run_queue_wait_s(kernel, i)
    if wait_s is not None and wait_s > now.lateness_s / 2:
        return "late wake-up: waited in this kernel's run queue"
    return "late wake-up: timer late, no run-queue wait (vCPU not running)"


def report(
    args: argparse.Namespace,
    paths: list[Path],
    episode_stats: list[TickStats],
    episode_ends: list[float],
    episode_kernel: list[KernelSample | None],
    gc_pauses: GcPauses,
    measure_from: float,
    stalls: list[tuple[int, float, float]] | None,
) -> None:
    """Print the figures of one run, and what was happening around every late tick."""
    episodes = [read_episode(p) for p in paths]
    period_s = 1 / 30
    stats = episode_stats[: args.ticks]
    lateness_ms = np.array([max(0.0, s.lateness_s) for s in stats]) * 1000.0
    work_ms = np.array([s.work_s for s in stats]) * 1000.0
    inputs_ms = np.array([s.input_to_command_s for s in stats if s.input_to_command_s is not None]) * 1000.0
    n_ticks = sum(e.n_ticks for e in episodes)
    no_policy = sum(int((~e.columns["policy_available"]).sum()) for e in episodes)
    human = sum(int(e.columns["human_present"].sum()) for e in episodes)
    policy_ms = np.array([s.policy_latency_s for s in stats if s.policy_latency_s is not None]) * 1000.0
    print(
        f"\nloop ticks measured: {len(stats)} (episode ticks recorded: {n_ticks}, "
        f"with operator input: {human})"
    )
    print(
        f"lateness ms   p50 {np.percentile(lateness_ms, 50):.3f}  p99 {np.percentile(lateness_ms, 99):.3f}  "
        f"max {lateness_ms.max():.3f}"
    )
    print(
        f"ticks late > half a period ({period_s * 500:.1f} ms): {int((lateness_ms > period_s * 500).sum())}; "
        f"overruns/missed: {sum(int(s.overrun) + s.missed_ticks for s in stats)}"
    )
    print(
        f"tick work ms  p50 {np.percentile(work_ms, 50):.3f}  p99 {np.percentile(work_ms, 99):.3f}  "
        f"max {work_ms.max():.3f}"
    )
    cpu_ms = np.array([s.work_usage.cpu_s for s in stats]) * 1000.0
    off_ms = np.array([s.off_cpu_s for s in stats]) * 1000.0
    print(
        f"  of which the loop thread ran (cpu) ms p50 {np.percentile(cpu_ms, 50):.3f}  "
        f"p99 {np.percentile(cpu_ms, 99):.3f}  max {cpu_ms.max():.3f}; was not running (off-cpu) ms "
        f"p50 {np.percentile(off_ms, 50):.3f}  p99 {np.percentile(off_ms, 99):.3f}  max {off_ms.max():.3f}; "
        f"context switches per tick: {np.mean([s.work_usage.voluntary_switches for s in stats]):.1f} "
        f"voluntary, {np.mean([s.work_usage.involuntary_switches for s in stats]):.2f} involuntary"
    )
    period_ms = period_s * 1000.0
    late = [i for i, ms in enumerate(lateness_ms) if ms > period_ms / 2]
    causes: dict[str, int] = {}
    for n_printed, i in enumerate(late):
        median_cpu_s = float(np.median(cpu_ms)) / 1000.0
        cause = late_tick_cause(stats, episode_kernel, i, period_s, median_cpu_s)
        causes[cause] = causes.get(cause, 0) + 1
        if n_printed >= 20:
            continue
        end = episode_ends[i]
        start = end - stats[i].work_s
        near_gc = [d * 1000 for t, d, _ in gc_pauses.pauses if start - 0.1 <= t <= start]
        line = (
            f"  late tick {i}: late {lateness_ms[i]:.1f} ms, "
            f"previous tick {describe_work(stats, i - 1, median_cpu_s)}, "
            f"{describe_kernel(episode_kernel, i)}, gc in the 100 ms before: "
            f"{', '.join(f'{d:.1f} ms' for d in near_gc) or 'none'}; cause: {cause}"
        )
        if stalls is not None:
            # the window from the previous tick's start (its work may have been stretched) to now
            window_start = start - stats[i].lateness_s - period_s - (work_ms[i - 1] / 1000 if i else 0.0)
            hits = [(c, d) for c, t, d in stalls if t + d >= window_start and t <= end]
            line += ", platform stalls then: " + (
                ", ".join(f"cpu {c} {d * 1000:.1f} ms" for c, d in hits) or "none"
            )
        print(line)
    if causes:
        print("late ticks by cause: " + "; ".join(f"{n} {c}" for c, n in sorted(causes.items())))
    if stalls is not None:
        long_stalls = [d for _, _, d in stalls if d > period_s / 2]
        print(
            f"platform stalls (a FIFO sleeper woken > 5 ms late): {len(stalls)}, "
            f"{len(long_stalls)} longer than half a period, max "
            f"{max((d for _, _, d in stalls), default=0.0) * 1000:.1f} ms"
        )
    gc_pauses.report(measure_from)
    if inputs_ms.size:
        print(
            f"operator input -> command ms  p50 {np.percentile(inputs_ms, 50):.2f}  "
            f"p99 {np.percentile(inputs_ms, 99):.2f}  (n={inputs_ms.size})"
        )
    if policy_ms.size:
        print(
            f"policy chunk latency ms  p50 {np.percentile(policy_ms, 50):.1f}  "
            f"p99 {np.percentile(policy_ms, 99):.1f}"
        )
    print(f"episode ticks without a policy action: {no_policy}")


if __name__ == "__main__":
    sys.exit(main())
