"""Autonomous evaluation of a checkpoint in simulation, split over worker processes.

Each rollout is an episode of the server's own control loop in ``autonomous`` mode (recorded
as ``EpisodeSource.EVALUATION`` with success and the highest subtask in its footer). Each worker
process builds its own MuJoCo adapter and in-process policy (torch is imported there, never in
the parent) and runs its share of the seeds; processes start with ``spawn`` so no MuJoCo or
torch state is forked. A rollout whose closed episode already exists is not run again (resume).
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_header_footer
from server.experiment.sim_station import SimClock, completed_episode, fresh_episode_id, make_station
from server.lab.rollouts import EvaluationSummary, RolloutResult, summarise


@dataclass(frozen=True)
class EvaluationJob:
    checkpoint: Path
    task: str
    seeds: tuple[int, ...]
    max_ticks: int
    out_dir: Path
    id_prefix: str
    metadata: dict[str, Any] = field(default_factory=dict)


def _result_from_file(path: Path, seed: int) -> RolloutResult:
    _header, footer = read_header_footer(path)
    assert footer is not None
    return RolloutResult(
        seed=seed,
        success=bool(footer.success),
        highest_subtask=int(footer.highest_subtask or 0),
        n_ticks=footer.n_ticks,
    )


ShareResult = tuple[list[RolloutResult], int]
ShareRunner = Callable[[list[EvaluationJob]], list[ShareResult]]


def run_share(job: EvaluationJob) -> ShareResult:
    """The rollouts of one share in this process (those already recorded are read back)."""
    return _run_share(job)


def _run_share(job: EvaluationJob) -> tuple[list[RolloutResult], int]:
    results: list[RolloutResult] = []
    todo = []
    for seed in job.seeds:
        done = completed_episode(job.out_dir, f"{job.id_prefix}-s{seed}")
        if done is not None:
            results.append(_result_from_file(done, seed))
        else:
            todo.append(seed)
    clock = SimClock()
    station = make_station(
        job.task, job.checkpoint, "autonomous", "blended", job.out_dir, job.seeds[0], clock
    )
    try:
        n_subtasks = station.adapter.spec.n_subtasks
        for seed in todo:
            episode_id = fresh_episode_id(job.out_dir, f"{job.id_prefix}-s{seed}")
            summary = run_sim_episode(
                station,
                clock,
                episode_id,
                job.task,
                seed,
                EpisodeSource.EVALUATION,
                job.metadata,
                job.max_ticks,
            )
            results.append(
                RolloutResult(seed, bool(summary.success), int(summary.highest_subtask or 0), summary.n_ticks)
            )
        station.sync_recorder()
    finally:
        station.close()
    return results, n_subtasks


def run_sim_episode(
    station: Any,
    clock: SimClock,
    episode_id: str,
    task: str,
    seed: int,
    source: EpisodeSource,
    metadata: dict[str, Any],
    max_ticks: int,
    before_tick: Any = None,
) -> Any:
    """One episode through ``Station.run_episode``, advancing the simulated clock every tick.

    ``before_tick(last_tick)`` (the simulated operator; ``None`` before the first tick) runs
    before each tick, on this thread, which is the loop's thread in non-real-time mode.
    Ends on success, or on timeout after ``max_ticks``.
    """
    period_s = station.config.loop.period_s

    def tick_hook(last_tick: Any) -> None:
        if before_tick is not None:
            before_tick(last_tick)
        clock.advance(period_s)

    return station.run_episode(
        episode_id=episode_id,
        task=task,
        seed=seed,
        source=source,
        metadata=metadata,
        max_ticks=max_ticks,
        before_tick=tick_hook,
    )


def split_seeds(seeds: list[int], n_workers: int) -> list[tuple[int, ...]]:
    """Consecutive, non-empty shares of ``seeds`` (order kept)."""
    n = max(1, min(n_workers, len(seeds)))
    size, extra = divmod(len(seeds), n)
    shares, start = [], 0
    for i in range(n):
        end = start + size + (1 if i < extra else 0)
        shares.append(tuple(seeds[start:end]))
        start = end
    return shares


def evaluate_checkpoint(
    checkpoint: Path,
    task: str,
    seeds: list[int],
    max_ticks: int,
    n_workers: int,
    out_dir: Path,
    id_prefix: str,
    metadata: dict[str, Any],
    run_shares: ShareRunner | None = None,
) -> EvaluationSummary:
    """One rollout per seed across ``n_workers`` processes; the summary of all of them.

    ``run_shares`` runs the shares elsewhere (the Ray executor: one task each); it returns
    ``run_share``'s result per job, in order.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = [
        EvaluationJob(checkpoint, task, share, max_ticks, out_dir, id_prefix, metadata)
        for share in split_seeds(seeds, n_workers)
    ]
    if run_shares is not None:
        parts = run_shares(jobs)
        results = [r for part, _ in parts for r in part]
        n_subtasks = parts[0][1]
    elif len(jobs) == 1:
        results, n_subtasks = _run_share(jobs[0])
    else:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=len(jobs), mp_context=context) as pool:
            parts = list(pool.map(_run_share, jobs))
        results = [r for part, _ in parts for r in part]
        n_subtasks = parts[0][1]
    return summarise(sorted(results, key=lambda r: r.seed), n_subtasks)
