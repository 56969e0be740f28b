"""Writes a finished (or resumed) experiment into the lab database (``server.lab.db``).

One experiment row, one lineage per method, one round per (method, round) with the checkpoint
it collected with and the first training seed's fine-tuned checkpoint, evaluation results, and
an episode row per recorded collection and evaluation episode. Idempotent: running it again
after a resume updates the same rows.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.core.episode_format import EPISODE_SUFFIX
from server.core.episode_reader import read_header_footer
from server.experiment.config import ExperimentConfig
from server.experiment.paths import Paths
from server.lab.db import (
    Checkpoint,
    CheckpointKind,
    Database,
    EpisodeRow,
    EpisodeStatus,
    Experiment,
    Lineage,
    Round,
    RoundStatus,
)


def _checkpoint(session: Session, path: str, kind: CheckpointKind, parent: Checkpoint | None) -> Checkpoint:
    row = session.scalars(select(Checkpoint).where(Checkpoint.path == path)).first()
    if row is None:
        row = Checkpoint(path=path, kind=kind, parent_id=parent.id if parent else None)
        session.add(row)
        session.flush()
    return row


def _episodes(session: Session, directory: Path, round_row: Round | None) -> None:
    if not directory.exists():
        return
    for path in sorted(directory.glob(f"*{EPISODE_SUFFIX}")):
        header, footer = read_header_footer(path)
        row = session.get(EpisodeRow, header.episode_id) or EpisodeRow(id=header.episode_id)
        row.round_id = round_row.id if round_row is not None else None
        row.path = str(path)
        row.source = header.source.value
        row.mode = header.mode
        row.seed = header.seed
        if footer is None:
            row.status = EpisodeStatus.INTERRUPTED
        else:
            row.n_ticks = footer.n_ticks
            row.end_reason = footer.reason
            row.success = footer.success
            row.highest_subtask = footer.highest_subtask
            row.status = (
                EpisodeStatus.INTERRUPTED if footer.reason == "interrupted" else EpisodeStatus.COMPLETE
            )
        session.add(row)


def record_experiment(url: str, config: ExperimentConfig, root: Path, steps: dict[str, Any]) -> int:
    """Upsert the experiment in ``root`` into the database at ``url``; returns its id."""
    paths = Paths(root)
    database = Database(url)
    database.create_all()
    name = f"{root.resolve().name}-{config.task}"
    with database.transaction() as session:
        experiment = session.scalars(select(Experiment).where(Experiment.name == name)).first()
        if experiment is None:
            experiment = Experiment(name=name, task=config.task, config=config.to_json())
            session.add(experiment)
            session.flush()
        base = _checkpoint(session, str(paths.base_checkpoint), CheckpointKind.BASE, None)
        base.metrics = {"evaluation": steps.get("base/evaluate", {}).get("result")}
        _episodes(session, paths.demos, None)
        _episodes(session, paths.base_evaluation, None)
        for method in config.methods:
            lineage = session.scalars(
                select(Lineage).where(
                    Lineage.experiment_id == experiment.id,
                    Lineage.mode == method.mode,
                    Lineage.training_target == method.training_target,
                )
            ).first()
            if lineage is None:
                lineage = Lineage(
                    experiment_id=experiment.id, mode=method.mode, training_target=method.training_target
                )
                session.add(lineage)
                session.flush()
            checkpoint_in = base
            for r in range(1, config.rounds + 1):
                key = f"{method.name}/round_{r}/seed_{config.training_seeds[0]}"
                round_row = session.scalars(
                    select(Round).where(Round.lineage_id == lineage.id, Round.index == r)
                ).first()
                if round_row is None:
                    round_row = Round(lineage_id=lineage.id, index=r, checkpoint_in_id=checkpoint_in.id)
                    session.add(round_row)
                    session.flush()
                _episodes(session, paths.episodes(method, r), round_row)
                if f"{key}/fine_tune" in steps:
                    out = _checkpoint(
                        session,
                        str(paths.checkpoint(method, r, config.training_seeds[0])),
                        CheckpointKind.FINE_TUNED,
                        base,
                    )
                    round_row.checkpoint_out_id = out.id
                    round_row.status = RoundStatus.TRAINED
                    evaluation = {
                        str(seed): steps.get(f"{method.name}/round_{r}/seed_{seed}/evaluate", {}).get(
                            "result"
                        )
                        for seed in config.training_seeds
                    }
                    round_row.evaluation = evaluation
                    out.metrics = {"evaluation": evaluation.get(str(config.training_seeds[0]))}
                    for seed in config.training_seeds:
                        _episodes(session, paths.evaluation(method, r, seed), round_row)
                    checkpoint_in = out
        experiment_id = experiment.id
    database.dispose()
    return experiment_id
