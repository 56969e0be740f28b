"""Module-level job functions for the job tests (subprocess jobs import them by name)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from server.lab.jobs import JobFailed, ProgressReporter


def count_ticks(report: ProgressReporter, *, paths: list[str]) -> dict[str, Any]:
    """A real small job: read episode files, report progress per file, return tick counts."""
    from server.core.episode_reader import read_episode

    counts = {}
    for i, path in enumerate(paths):
        counts[Path(path).stem] = read_episode(Path(path)).n_ticks
        report((i + 1) / len(paths), f"read {i + 1}/{len(paths)}")
    print("counted", sum(counts.values()), "ticks")
    return {"ticks": counts}


def fail_with_message(report: ProgressReporter, **_: Any) -> dict[str, Any]:
    report(0.25, "about to fail")
    raise JobFailed("the training data has no intervention ticks; collect corrections first")


def die_hard(report: ProgressReporter, **_: Any) -> dict[str, Any]:
    report(0.5, "about to exit")
    os._exit(3)


def fake_fine_tune(
    report: ProgressReporter,
    *,
    checkpoint_in: str,
    data_dirs: list[str],
    output_dir: str,
    num_steps: int | None,
    training_target: str,
) -> dict[str, Any]:
    """Writes a marker 'checkpoint' listing the linked episodes it was given (no torch)."""
    files = sorted(p.name for d in data_dirs for p in Path(d).glob("*.episode"))
    out = Path(output_dir)
    out.mkdir(parents=True)
    (out / "episodes.txt").write_text("\n".join(files))
    report(0.5, "half way")
    return {
        "checkpoint_path": str(out),
        "metrics": {"n_files": len(files), "base": checkpoint_in, "target": training_target},
    }


def fake_evaluate(
    report: ProgressReporter,
    *,
    checkpoint_path: str,
    task: str,
    n_rollouts: int,
    seed: int,
    max_ticks: int,
    record_dir: str,
    id_prefix: str,
    metadata: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Real rollouts on the fake adapter with a proportional reaching policy (no MuJoCo, no torch)."""
    from robot_adapters.fake import FakeAdapter
    from server.lab.rollouts import RolloutConfig, RolloutRecording, run_rollouts
    from tests.server.lab.policies import ReachPolicy

    recording = RolloutRecording(Path(record_dir), task, id_prefix, metadata=metadata or {})
    with FakeAdapter() as adapter:
        summary = run_rollouts(
            ReachPolicy(), adapter, RolloutConfig(n_rollouts, seed, max_ticks), report, recording
        )
    return {"checkpoint_path": checkpoint_path, "task": task, **summary.to_json()}


def report_environment(report: ProgressReporter) -> dict[str, Any]:
    """What the child runs with: its niceness and thread caps, and whether numpy came in early."""
    import sys

    numpy_was_imported = "numpy" in sys.modules
    return {
        "niceness": os.nice(0),
        "omp": os.environ.get("OMP_NUM_THREADS"),
        "openblas": os.environ.get("OPENBLAS_NUM_THREADS"),
        "numpy_before_target": numpy_was_imported,
        "idle": hasattr(os, "SCHED_IDLE") and os.sched_getscheduler(0) == os.SCHED_IDLE,
    }
