"""bench/server_loop.py's attribution of late ticks, on hand-built tick histories."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

from server.station.loop_types import TickStats
from server.station.thread_usage import ThreadUsage

PERIOD_S = 1 / 30
MEDIAN_CPU_S = 0.005


@pytest.fixture(scope="module")
def bench() -> ModuleType:
    path = Path(__file__).resolve().parents[1] / "bench" / "server_loop.py"
    spec = importlib.util.spec_from_file_location("bench_server_loop", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def tick(
    lateness_ms: float = 0.0, work_ms: float = 5.0, cpu_ms: float | None = None, **switches: int
) -> TickStats:
    usage = ThreadUsage(
        (work_ms if cpu_ms is None else cpu_ms) / 1000,
        switches.get("voluntary", 0),
        switches.get("involuntary", 0),
    )
    return TickStats(lateness_ms / 1000, PERIOD_S, work_ms / 1000, False, 0, True, True, None, None, usage)


def cause(bench: ModuleType, ticks: list[TickStats], kernel: list[object] | None = None) -> str:
    kernel = kernel or [None] * len(ticks)
    result: str = bench.late_tick_cause(ticks, kernel, len(ticks) - 1, PERIOD_S, MEDIAN_CPU_S)
    return result


def test_long_previous_work_is_split_by_what_the_thread_did(bench: ModuleType) -> None:
    late = 80.0 - PERIOD_S * 1000  # the previous tick finished this far past this deadline
    assert "host slower" in cause(bench, [tick(), tick(work_ms=80, cpu_ms=78), tick(late)])
    assert "host slower" not in cause(bench, [tick(), tick(work_ms=80, cpu_ms=12), tick(late)])
    assert "work ran long on CPU" in cause(bench, [tick(), tick(work_ms=80, cpu_ms=45), tick(late)])
    assert "blocked" in cause(bench, [tick(), tick(work_ms=80, cpu_ms=5, voluntary=2), tick(late)])
    assert "vCPU not running" in cause(bench, [tick(), tick(work_ms=80, cpu_ms=5), tick(late)])
    # involuntary switches alone do not say where the time went; the run-queue wait does
    sample = bench.KernelSample
    run_delay_ns = [0, 1_000_000, 70_000_000, 70_000_000]  # 69 ms queued during the long tick
    queued = [sample(ns, (0.0, 0.0), 0) for ns in run_delay_ns]
    ticks = [tick(), tick(), tick(work_ms=80, cpu_ms=5, involuntary=3), tick(late)]
    assert "run queue" in cause(bench, ticks, queued)
    assert "vCPU not running" in cause(bench, ticks)


def test_a_delay_carried_over_names_the_tick_that_caused_it(bench: ModuleType) -> None:
    period_ms = PERIOD_S * 1000
    b_late = 80.0 - period_ms  # A worked 80 ms: B starts as soon as A ends
    c_late = b_late + 5.0 - period_ms  # B's short work does not make up the delay
    ticks = [tick(), tick(work_ms=80, cpu_ms=78), tick(b_late, work_ms=5), tick(c_late)]
    assert cause(bench, ticks) == (
        "previous tick's work ran long on CPU, over 3x the median tick's CPU (host slower) (carried over)"
    )
    # a tick late although the previous one finished well in time is a late wake-up
    assert cause(bench, [tick(), tick(), tick(20.0)]).startswith("late wake-up")


def test_a_late_wake_up_says_whether_this_kernel_kept_the_thread_waiting(bench: ModuleType) -> None:
    sample = bench.KernelSample
    quiet = [sample(0, (0.0, 0.0), 1), sample(1_000_000, (0.0, 0.0), 1), sample(2_000_000, (0.0, 0.0), 1)]
    queued = [sample(0, (0.0, 0.0), 1), sample(1_000_000, (0.0, 0.0), 1), sample(17_000_000, (0.0, 0.0), 1)]
    ticks = [tick(), tick(), tick(20.0)]
    assert "timer late" in cause(bench, ticks, quiet)
    assert "run queue" in cause(bench, ticks, queued)
