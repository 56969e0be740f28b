"""The lab's two background jobs: fine-tuning a round's policy and evaluating a checkpoint.

Fine-tuning a round aggregates the lineage's data so far (DAgger): every collection episode of
rounds ``0..k`` that is complete or interrupted (never a discarded one), plus the experiment's
base demonstrations (``config["demo_dirs"]``), and trains from the round's checkpoint in with
IWR. The episode files are linked (symlinks, never copied or moved) into the job's data folder.
On success the new checkpoint is recorded as the round's checkpoint out and, unless asked not
to, hot-loaded into the policy worker with a ``LoadRequest``.

Both job bodies run in a spawned subprocess (``server.lab.jobs.run_in_subprocess``) named by
``LabConfig.fine_tune_target`` / ``evaluate_target``, so torch never enters the server process.
The fine-tune reports through the trainer's per-step callback: the job's progress and its message
(``training step 12/40: loss 0.0412, 850 samples/s``), never by reading console output.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from policy_worker.progress import TrainingProgress
from server.core.episode_format import EPISODE_SUFFIX, EpisodeSource
from server.core.episode_metadata import (
    CHECKPOINT_ID,
    CHECKPOINT_PATH,
    ROUND_ID,
    TRAINING_TARGET,
    method_name,
    provenance,
)
from server.lab.checkpoint_roots import confine_checkpoint_path
from server.lab.context import LabContext
from server.lab.db import (
    Checkpoint,
    CheckpointKind,
    Conflict,
    Database,
    EpisodeRow,
    EpisodeStatus,
    Job,
    JobKind,
    Lineage,
    Round,
    RoundStatus,
    fetch,
    utc_now,
)
from server.lab.jobs import JobContext, JobFailed, ProgressReporter, run_in_subprocess

# A failed episode (the recorder stopped it) keeps every tick written before the failure: those
# are real corrections, so they are trained on and exported like an interrupted one.
TRAINABLE_STATUSES = (EpisodeStatus.COMPLETE, EpisodeStatus.INTERRUPTED, EpisodeStatus.FAILED)


def aggregated_episodes(session: Session, round_: Round) -> list[EpisodeRow]:
    """The lineage's trainable collection episodes of rounds up to and including ``round_``."""
    query = (
        select(EpisodeRow)
        .join(Round, EpisodeRow.round_id == Round.id)
        .where(
            Round.lineage_id == round_.lineage_id,
            Round.index <= round_.index,
            EpisodeRow.source == EpisodeSource.COLLECTION.value,
            EpisodeRow.status.in_(TRAINABLE_STATUSES),
            EpisodeRow.path.is_not(None),
        )
        .order_by(Round.index, EpisodeRow.started_at)
    )
    return list(session.scalars(query))


def start_fine_tune(
    lab: LabContext, session: Session, round_: Round, *, num_steps: int | None, hot_load: bool
) -> int:
    """Queue the fine-tune job of ``round_`` in ``session``'s transaction; return the job id."""
    if round_.status in (RoundStatus.FINE_TUNING, RoundStatus.TRAINED):
        raise Conflict(
            f"round {round_.id} is {round_.status.value}; only a collecting or failed round trains"
        )
    running = [e.id for e in round_.episodes if e.status == EpisodeStatus.RUNNING]
    if running:
        raise Conflict(f"stop episode {running[0]} before fine-tuning round {round_.id}")
    episodes = aggregated_episodes(session, round_)
    if not episodes:
        raise Conflict(f"round {round_.id} has no complete episodes in its lineage yet; collect some first")
    lineage: Lineage = round_.lineage
    checkpoint_in = fetch(session, Checkpoint, round_.checkpoint_in_id, "checkpoint")
    roots = lab.config.checkpoint_root_dirs
    checkpoint_in_path = str(confine_checkpoint_path(checkpoint_in.path, roots))  # absolute, under a root
    demo_dirs = [str(d) for d in lineage.experiment.config.get("demo_dirs", [])]
    episode_paths = {e.id: str(e.path) for e in episodes}
    out_name = f"exp{lineage.experiment_id}-lineage{lineage.id}-round{round_.index}"
    params: dict[str, Any] = {
        "checkpoint_in": checkpoint_in_path,
        "episode_ids": sorted(episode_paths),
        "demo_dirs": demo_dirs,
        "num_steps": num_steps,
        "hot_load": hot_load,
        "training_target": lineage.training_target,
    }
    config = lab.config
    loader = lab.checkpoint_loader
    round_id, training_target = round_.id, lineage.training_target

    def body(context: JobContext) -> dict[str, Any]:
        data_dir = config.jobs_dir / f"job-{context.job_id}" / "data"
        link_episodes(episode_paths, data_dir)
        output_dir = roots[0] / f"{out_name}-job{context.job_id}"  # absolute: the record names it
        context.report(0.0, f"fine-tuning on {len(episode_paths)} episodes (+{len(demo_dirs)} demo folders)")
        kwargs = {
            "checkpoint_in": checkpoint_in_path,
            "data_dirs": [str(data_dir), *demo_dirs],
            "output_dir": str(output_dir),
            "num_steps": num_steps,
            "training_target": training_target,
        }
        result = run_in_subprocess(
            context,
            config.fine_tune_target,
            kwargs,
            timeout_s=config.job_timeout_s,
            idle_priority=config.job_idle_priority,
        )
        if "checkpoint_path" not in result:
            raise JobFailed("the fine-tuning function returned no checkpoint_path")
        if hot_load:
            idle = wait_for_no_running_episode(lab.db, config.hot_load_wait_s, context.log)
            path = str(result["checkpoint_path"])
            result["hot_loaded"] = (
                _hot_load(context, loader, path) if idle else "deferred: an episode is running"
            )
        else:
            result["hot_loaded"] = None
        return result

    def on_success(db_session: Session, job: Job, result: dict[str, Any]) -> None:
        row = fetch(db_session, Round, round_id, "round")
        checkpoint = Checkpoint(
            path=str(result["checkpoint_path"]),
            kind=CheckpointKind.FINE_TUNED,
            parent_id=row.checkpoint_in_id,
            metrics=dict(result.get("metrics") or {}),
        )
        db_session.add(checkpoint)
        db_session.flush()
        row.checkpoint_out_id = checkpoint.id
        row.status = RoundStatus.TRAINED
        job.checkpoint_id = checkpoint.id
        job.message = f"checkpoint {checkpoint.id} written to {checkpoint.path}"

    def on_failure(db_session: Session, _job: Job, _message: str) -> None:
        fetch(db_session, Round, round_id, "round").status = RoundStatus.FAILED

    job_id = lab.jobs.submit(
        JobKind.FINE_TUNE,
        body,
        params=params,
        round_id=round_.id,
        on_success=on_success,
        on_failure=on_failure,
        session=session,
    )
    round_.status = RoundStatus.FINE_TUNING
    round_.fine_tune_job_id = job_id
    return job_id


def start_evaluation(
    lab: LabContext,
    session: Session,
    checkpoint: Checkpoint,
    *,
    task: str,
    n_rollouts: int,
    seed: int,
    max_ticks: int,
    round_id: int | None,
) -> int:
    """Queue an autonomous evaluation of ``checkpoint`` in simulation; return the job id."""
    config = lab.config
    kwargs: dict[str, Any] = {
        "checkpoint_path": str(confine_checkpoint_path(checkpoint.path, config.checkpoint_root_dirs)),
        "task": task,
        "n_rollouts": n_rollouts,
        "seed": seed,
        "max_ticks": max_ticks,
    }
    checkpoint_id = checkpoint.id
    kwargs["metadata"] = _evaluation_metadata(session, checkpoint_id, round_id)

    def body(context: JobContext) -> dict[str, Any]:
        context.report(0.0, f"evaluating checkpoint {checkpoint_id}: {n_rollouts} rollouts from seed {seed}")
        record = {
            "record_dir": str(config.evaluations_dir / f"job-{context.job_id}"),
            "id_prefix": f"job{context.job_id}",
        }
        return run_in_subprocess(
            context,
            config.evaluate_target,
            {**kwargs, **record},
            timeout_s=config.job_timeout_s,
            idle_priority=config.job_idle_priority,
        )

    def on_success(db_session: Session, _job: Job, result: dict[str, Any]) -> None:
        row = fetch(db_session, Checkpoint, checkpoint_id, "checkpoint")
        row.metrics = {**row.metrics, "evaluation": result}
        if round_id is not None:
            fetch(db_session, Round, round_id, "round").evaluation = result
        for rollout in result.get("rollouts", []):
            if rollout.get("episode_path"):
                db_session.add(evaluation_episode_row(rollout, round_id))

    return lab.jobs.submit(
        JobKind.EVALUATION,
        body,
        params=kwargs,
        round_id=round_id,
        checkpoint_id=checkpoint_id,
        on_success=on_success,
        session=session,
    )


def _evaluation_metadata(session: Session, checkpoint_id: int, round_id: int | None) -> dict[str, Any]:
    """The rollouts' episode metadata: the checkpoint, and with a round its lineage's method and,
    when the checkpoint is the round's own, the round of the checkpoint in the analysis'
    numbering: round index i collects with its checkpoint in (round i) and fine-tunes its
    checkpoint out (round i + 1)."""
    if round_id is None:
        return {CHECKPOINT_ID: checkpoint_id}
    round_ = fetch(session, Round, round_id, "round")
    lineage = round_.lineage
    checkpoint_round = {round_.checkpoint_in_id: round_.index, round_.checkpoint_out_id: round_.index + 1}
    return provenance(
        round_index=checkpoint_round.get(checkpoint_id),
        lineage=lineage.id,
        method=method_name(lineage.mode, lineage.training_target),
        more={CHECKPOINT_ID: checkpoint_id, ROUND_ID: round_id, TRAINING_TARGET: lineage.training_target},
    )


def evaluation_episode_row(rollout: dict[str, Any], round_id: int | None) -> EpisodeRow:
    """Index one recorded evaluation rollout (``server.lab.rollouts.RolloutResult`` as JSON)."""
    path = Path(str(rollout["episode_path"]))
    now = utc_now()
    return EpisodeRow(
        id=path.name.removesuffix(EPISODE_SUFFIX),
        round_id=round_id,
        path=str(path),
        source=EpisodeSource.EVALUATION.value,
        mode="autonomous",
        seed=int(rollout["seed"]),
        n_ticks=int(rollout["n_ticks"]),
        status=EpisodeStatus.COMPLETE,
        end_reason="success" if rollout["success"] else "timeout",
        success=bool(rollout["success"]),
        highest_subtask=int(rollout["highest_subtask"]),
        started_at=now,
        ended_at=now,
    )


def link_episodes(episode_paths: dict[str, str], data_dir: Path) -> None:
    """Symlink each episode file into ``data_dir`` (the originals are never touched)."""
    data_dir.mkdir(parents=True, exist_ok=True)
    for episode_id, path in episode_paths.items():
        source = Path(path).resolve()
        if not source.is_file():
            raise JobFailed(f"episode {episode_id}: file {source} is missing")
        os.symlink(source, data_dir / f"{episode_id}{EPISODE_SUFFIX}")


def running_episode_id(db: Database) -> str | None:
    with db.session() as session:
        return session.scalars(
            select(EpisodeRow.id).where(EpisodeRow.status == EpisodeStatus.RUNNING)
        ).first()


def wait_for_no_running_episode(db: Database, timeout_s: float, log: Callable[[str], None]) -> bool:
    """A new checkpoint goes live between episodes, never inside one: wait (polling each second)
    until no episode is running; False if one still is after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    running = running_episode_id(db)
    if running is not None:
        log(f"waiting for episode {running} to end before hot-loading (up to {timeout_s:.0f} s)")
    while running is not None:
        if time.monotonic() >= deadline:
            log(f"episode {running} is still running: not hot-loaded; use POST /api/checkpoints/{{id}}/load")
            return False
        time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))
        running = running_episode_id(db)
    return True


def _hot_load(context: JobContext, loader: Any, checkpoint_path: str) -> str:
    if loader is None:
        context.log("no worker configured: the new checkpoint was not hot-loaded")
        return "not configured"
    try:
        detail = str(loader.load(checkpoint_path))
    except Exception as exc:  # the checkpoint is still recorded; say why it is not live
        context.log(f"hot-load failed: {type(exc).__name__}: {exc}")
        return f"failed: {type(exc).__name__}: {exc}"
    context.log(f"worker loaded {checkpoint_path}: {detail}")
    return f"loaded: {detail}"


# ------------------------------------------------------------------ default job functions
# These run in the job's subprocess (``LabConfig.*_target``); torch and MuJoCo are imported here only.


class TrainingReporter:
    """Forwards the trainer's per-step ``TrainingProgress`` to the job: progress moves from
    ``start`` to ``start + span`` over the steps, the message names the step, loss and rate.

    At most one report per ``min_delta`` of progress (each is a database write), and always the last step.
    """

    def __init__(
        self, report: ProgressReporter, start: float = 0.02, span: float = 0.93, min_delta: float = 0.01
    ) -> None:
        if not (start >= 0.0 and span > 0.0 and start + span <= 1.0 and min_delta >= 0.0):
            raise ValueError("need 0 <= start, span > 0, start + span <= 1 and min_delta >= 0")
        self._report = report
        self._start, self._span, self._min_delta = start, span, min_delta
        self._last = -math.inf

    def __call__(self, progress: TrainingProgress) -> None:
        fraction = self._start + self._span * progress.fraction
        if progress.step < progress.total_steps and fraction - self._last < self._min_delta:
            return
        self._last = fraction
        self._report(fraction, progress.describe())


def fine_tune_policy(
    report: ProgressReporter,
    *,
    checkpoint_in: str,
    data_dirs: list[str],
    output_dir: str,
    num_steps: int | None,
    training_target: str,
) -> dict[str, Any]:
    """IWR fine-tuning with ``policy_worker.training.fine_tune`` (the preset's recipe); the
    trainer's per-step callback reports the job's progress (:class:`TrainingReporter`)."""
    from policy_worker.checkpoint import read_checkpoint_config
    from policy_worker.training import fine_tune

    report(0.01, f"loading {len(data_dirs)} data folders (training target: {training_target})")
    path = fine_tune(
        Path(checkpoint_in),
        tuple(Path(d) for d in data_dirs),
        Path(output_dir),
        num_steps=num_steps,
        progress=False,
        torch_threads=1,  # a shared CPU: leave the other cores to the server
        on_progress=TrainingReporter(report),
    )
    info = read_checkpoint_config(path).get("info", {})
    metrics = {
        k: info[k] for k in ("steps", "samples", "d_i", "d_r", "final_loss", "first_loss") if k in info
    }
    return {"checkpoint_path": str(path), "metrics": metrics}


def evaluate_in_simulation(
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
    """N seeded rollouts of the checkpoint (in-process policy) on the MuJoCo adapter, each
    recorded as an EVALUATION episode under ``record_dir`` with ``metadata`` in its header."""
    from policy_worker.local_policy import LocalDiffusionPolicy
    from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
    from server.lab.rollouts import RolloutConfig, RolloutRecording, run_rollouts

    policy = LocalDiffusionPolicy.from_checkpoint(Path(checkpoint_path), seed=seed)
    config = RolloutConfig(n_rollouts=n_rollouts, seed=seed, max_ticks=max_ticks)
    recording = RolloutRecording(
        Path(record_dir), task, id_prefix, metadata={**(metadata or {}), CHECKPOINT_PATH: checkpoint_path}
    )
    with MujocoAdapter(MujocoConfig(task=task.lower())) as adapter:
        summary = run_rollouts(policy, adapter, config, progress=report, recording=recording)
    return {"checkpoint_path": checkpoint_path, "task": task, **summary.to_json()}
