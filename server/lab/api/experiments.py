"""``/api/experiments``: experiments, each with one lineage per method, and their HDF5 export."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, status
from fastapi.responses import FileResponse
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.lab.api.deps import LabRoute, get_lab, get_session
from server.lab.api.schemas import ExperimentCreate, ExperimentOut, ExperimentUpdate, MethodIn
from server.lab.api.validation import IdPath
from server.lab.auth import require_staff
from server.lab.context import LabContext
from server.lab.db import Conflict, EpisodeRow, Experiment, Lineage, Round, fetch
from server.lab.export_hdf5 import export_episode_rows

router = APIRouter(
    prefix="/api/experiments",
    tags=["experiments"],
    dependencies=[Depends(require_staff)],
    route_class=LabRoute,
)
SessionDep = Annotated[Session, Depends(get_session)]
LabDep = Annotated[LabContext, Depends(get_lab)]


def _add_methods(session: Session, experiment: Experiment, methods: list[MethodIn]) -> None:
    existing = {(lin.mode, lin.training_target) for lin in experiment.lineages}
    for method in methods:
        if (method.mode, method.training_target) in existing:
            raise Conflict(f"experiment {experiment.id} already has {method.mode}/{method.training_target}")
        experiment.lineages.append(Lineage(mode=method.mode, training_target=method.training_target))


def _check_name_free(session: Session, name: str) -> None:
    if session.scalars(select(Experiment.id).where(Experiment.name == name)).first() is not None:
        raise Conflict(f"an experiment named {name!r} already exists")


def _commit_unique_name(session: Session, name: str) -> None:
    try:
        session.commit()
    except IntegrityError as exc:
        session.rollback()
        raise Conflict(f"an experiment named {name!r} already exists") from exc


@router.post(
    "",
    summary="Create an experiment with one lineage per method",
    response_model=ExperimentOut,
    status_code=status.HTTP_201_CREATED,
)
def create_experiment(body: ExperimentCreate, session: SessionDep) -> Experiment:
    _check_name_free(session, body.name)
    experiment = Experiment(name=body.name, task=body.task, n_subtasks=body.n_subtasks, config=body.config)
    session.add(experiment)
    _add_methods(session, experiment, body.methods)
    _commit_unique_name(session, body.name)
    return experiment


@router.get("", summary="List experiments", response_model=list[ExperimentOut])
def list_experiments(session: SessionDep) -> list[Experiment]:
    return list(session.scalars(select(Experiment).order_by(Experiment.id)))


@router.get("/{experiment_id}", summary="One experiment and its lineages", response_model=ExperimentOut)
def get_experiment(experiment_id: IdPath, session: SessionDep) -> Experiment:
    return fetch(session, Experiment, experiment_id, "experiment")


@router.patch(
    "/{experiment_id}",
    summary="Rename, replace the config, or add methods (lineages are never removed)",
    response_model=ExperimentOut,
)
def update_experiment(experiment_id: IdPath, body: ExperimentUpdate, session: SessionDep) -> Experiment:
    experiment = fetch(session, Experiment, experiment_id, "experiment")
    if body.name is not None and body.name != experiment.name:
        _check_name_free(session, body.name)
        experiment.name = body.name
    if body.config is not None:
        experiment.config = body.config
    _add_methods(session, experiment, body.add_methods)
    _commit_unique_name(session, experiment.name)
    return experiment


@router.delete(
    "/{experiment_id}",
    summary="Delete an experiment that has no rounds yet (recorded data is never deleted)",
    status_code=status.HTTP_204_NO_CONTENT,
)
def delete_experiment(experiment_id: IdPath, session: SessionDep) -> None:
    experiment = fetch(session, Experiment, experiment_id, "experiment")
    n_rounds = session.scalar(
        select(func.count(Round.id)).join(Lineage).where(Lineage.experiment_id == experiment_id)
    )
    if n_rounds:
        raise Conflict(f"experiment {experiment_id} has {n_rounds} rounds; it is kept with its data")
    session.delete(experiment)
    session.commit()


@router.get(
    "/{experiment_id}/export.hdf5",
    summary="Export every trainable episode of the experiment to a robomimic-style HDF5 file",
    response_class=FileResponse,
    responses={200: {"content": {"application/x-hdf5": {}}}},
)
def export_experiment(
    experiment_id: IdPath, session: SessionDep, lab: LabDep, include_evaluation: bool = False
) -> FileResponse:
    experiment = fetch(session, Experiment, experiment_id, "experiment")
    rows = list(
        session.scalars(
            select(EpisodeRow)
            .join(Round, EpisodeRow.round_id == Round.id)
            .join(Lineage, Round.lineage_id == Lineage.id)
            .where(Lineage.experiment_id == experiment_id)
            .order_by(Lineage.id, Round.index, EpisodeRow.started_at)
        )
    )
    out = lab.config.exports_dir / f"experiment-{experiment_id}.hdf5"
    attrs = {"experiment": experiment.name, "task": experiment.task}
    export_episode_rows(rows, out, attrs=attrs, include_evaluation=include_evaluation)
    return FileResponse(out, media_type="application/x-hdf5", filename=out.name)
