"""Is a slow simulation step the physics or the machine? Per-step cost, replayed twice.

Usage: MUJOCO_GL=egl python bench/step_jitter.py [--task lift] [--steps 3000] [--passes 2]
    [--rt-priority 20]

Steps ``MujocoAdapter.command`` alone in one thread (no server, no worker), with the same seed
and the same seeded random actions in every pass, so every pass goes through exactly the same
physics states (MuJoCo is deterministic for identical inputs). For every step it measures the
wall time and the thread's CPU time. Prints per pass p50/p99/max of both, the steps slower than
half a 30 Hz period, and whether the slow steps are the same indices in every pass: a slow step
that repeats at the same index is the physics (that state is expensive to simulate); one that
does not repeat, with CPU time as long as wall time and no context switch, is the machine
running the thread more slowly than usual (the host or hypervisor), which no code here controls.

``--rt-priority`` is there to show one trap: this bench never sleeps, so a SCHED_FIFO thread
running it hits the kernel's real-time throttling (``kernel.sched_rt_runtime_us``, by default
950 ms per second) and is stopped for about 50 ms every second, off CPU with one context
switch. The control loop sleeps most of every period (its work is about a third of it), so it
never reaches that budget; a loop that overran persistently at SCHED_FIFO would.

``--neighbour-load`` pins this process to CPU 0 and keeps the other CPUs busy with a float
matrix product (what the policy worker's inference does beside the loop) during the even
passes: if the same steps cost more CPU time when the other vCPU works, the vCPUs share
hardware on the host (a physical core's hyperthreads, or its power budget), and the loop's tick
gets slower whenever the worker infers, however the guest schedules them.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
from server.station.thread_usage import thread_usage

Array = npt.NDArray[np.float64]

_MATMUL_LOAD = (
    "import numpy as np; a = np.random.default_rng(0).random((256, 256))\nwhile True: a = np.tanh(a @ a)"
)


def start_neighbour_load(cpus: list[int]) -> list[subprocess.Popen[bytes]]:
    """One single-threaded matrix-product process pinned to each of ``cpus``."""
    loads = []
    for cpu in cpus:
        env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
        proc = subprocess.Popen([sys.executable, "-c", _MATMUL_LOAD], env=env)
        os.sched_setaffinity(proc.pid, {cpu})
        loads.append(proc)
    return loads


def one_pass(task: str, steps: int, episode_steps: int) -> tuple[Array, Array, Array, Array]:
    """Per-step wall ms, cpu ms, context switches and end-effector position, reset every episode."""
    rng = np.random.default_rng(0)
    wall, cpu, switches = np.zeros(steps), np.zeros(steps), np.zeros(steps)
    states = np.zeros((steps, 3))
    with MujocoAdapter(MujocoConfig(task=task, horizon_steps=episode_steps + 10)) as adapter:
        for i in range(steps):
            if i % episode_steps == 0:
                adapter.reset(i // episode_steps)
            action = rng.uniform(-0.6, 0.6, 7)
            action[6] = 1.0 if (i // 60) % 2 else -1.0  # open and close the gripper now and then
            before, t0 = thread_usage(), time.perf_counter()
            adapter.command(action)
            observation = adapter.observe()
            wall[i] = (time.perf_counter() - t0) * 1000.0
            used = thread_usage() - before
            cpu[i] = used.cpu_s * 1000.0
            switches[i] = used.voluntary_switches + used.involuntary_switches
            states[i] = observation["robot0_eef_pos"]
    return wall, cpu, switches, states


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="lift")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--episode-steps", type=int, default=500)
    parser.add_argument("--passes", type=int, default=2)
    parser.add_argument("--slow-ms", type=float, default=1000.0 / 30.0 / 2.0)
    parser.add_argument("--rt-priority", type=int, default=None, help="SCHED_FIFO priority (Linux)")
    parser.add_argument(
        "--neighbour-load",
        action="store_true",
        help="keep the other CPUs busy with a matrix product during odd-numbered passes",
    )
    args = parser.parse_args()
    if args.rt_priority is not None:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
    slow_sets, trajectories = [], []
    cpus = sorted(os.sched_getaffinity(0))
    if args.neighbour_load:
        os.sched_setaffinity(0, {cpus[0]})  # the steps on the first CPU, the load on the others
    for p in range(args.passes):
        loads = start_neighbour_load(cpus[1:]) if args.neighbour_load and p % 2 else []
        try:
            wall, cpu, switches, states = one_pass(args.task, args.steps, args.episode_steps)
        finally:
            for load in loads:
                load.kill()
                load.wait()
        trajectories.append(states)
        slow = np.flatnonzero(wall > args.slow_ms)
        slow_sets.append(set(slow.tolist()))
        print(
            f"pass {p}{' (other CPUs busy)' if loads else ''}: wall ms p50 {np.percentile(wall, 50):.2f} "
            f"p99 {np.percentile(wall, 99):.2f} "
            f"max {wall.max():.1f}; cpu ms p50 {np.percentile(cpu, 50):.2f} p99 {np.percentile(cpu, 99):.2f} "
            f"max {cpu.max():.1f}; steps over {args.slow_ms:.1f} ms: {slow.size}",
            flush=True,
        )
        for i in slow[:15]:
            print(f"  step {i}: wall {wall[i]:.1f} ms, cpu {cpu[i]:.1f} ms, switches {switches[i]:.0f}")
    if len(slow_sets) > 1:
        same = all(np.array_equal(trajectories[0], t) for t in trajectories[1:])
        print(f"every pass went through the same states (end-effector path bit for bit): {same}")
        common = set.intersection(*slow_sets)
        union = set.union(*slow_sets)
        print(
            f"slow steps in every pass: {len(common)} of {len(union)} slow in any pass"
            + (f" (indices {sorted(common)[:15]})" if common else "")
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
