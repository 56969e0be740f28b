"""Checkpoints, rounds of a lineage, fine-tuning and evaluation jobs, and a round's HDF5 export.

A lineage's rounds form a chain: round 0 starts from a registered base checkpoint; round k+1
can only be created once round k is trained, and starts from round k's checkpoint out unless
another checkpoint is named.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, status
from fastapi.responses import FileResponse
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.lab.api.deps import LabRoute, get_lab, get_session
from server.lab.api.schemas import (
    CheckpointCreate,
    CheckpointLoaded,
    CheckpointOut,
    EpisodeOut,
    EvaluationRequest,
    FineTuneRequest,
    JobOut,
    RoundCreate,
    RoundDetail,
    RoundOut,
)
from server.lab.api.validation import IdPath, unprocessable
from server.lab.auth import require_staff
from server.lab.checkpoint_roots import confine_checkpoint_path
from server.lab.context import LabContext
from server.lab.db import Checkpoint, CheckpointKind, Conflict, Job, Lineage, Round, RoundStatus, fetch
from server.lab.export_hdf5 import export_episode_rows
from server.lab.round_jobs import running_episode_id, start_evaluation, start_fine_tune

router = APIRouter(tags=["rounds"], dependencies=[Depends(require_staff)], route_class=LabRoute)
SessionDep = Annotated[Session, Depends(get_session)]
LabDep = Annotated[LabContext, Depends(get_lab)]


# ----------------------------------------------------------------------------- checkpoints


@router.post(
    "/api/checkpoints",
    summary="Register a base checkpoint (a path on the worker's machine, under a checkpoint root)",
    response_model=CheckpointOut,
    status_code=status.HTTP_201_CREATED,
    responses={400: {"description": "the path is outside every checkpoint root"}},
)
def register_checkpoint(body: CheckpointCreate, session: SessionDep, lab: LabDep) -> Checkpoint:
    path = confine_checkpoint_path(body.path, lab.config.checkpoint_root_dirs)
    checkpoint = Checkpoint(path=str(path), kind=CheckpointKind.BASE, metrics=body.metrics)
    session.add(checkpoint)
    session.commit()
    return checkpoint


@router.get("/api/checkpoints", summary="List checkpoints", response_model=list[CheckpointOut])
def list_checkpoints(session: SessionDep) -> list[Checkpoint]:
    return list(session.scalars(select(Checkpoint).order_by(Checkpoint.id)))


@router.get("/api/checkpoints/{checkpoint_id}", summary="One checkpoint", response_model=CheckpointOut)
def get_checkpoint(checkpoint_id: IdPath, session: SessionDep) -> Checkpoint:
    return fetch(session, Checkpoint, checkpoint_id, "checkpoint")


@router.post(
    "/api/checkpoints/{checkpoint_id}/evaluate",
    summary="Start an autonomous evaluation of a checkpoint in simulation (N seeded rollouts)",
    response_model=JobOut,
    status_code=status.HTTP_202_ACCEPTED,
)
def evaluate_checkpoint(
    checkpoint_id: IdPath, body: EvaluationRequest, session: SessionDep, lab: LabDep
) -> Job:
    checkpoint = fetch(session, Checkpoint, checkpoint_id, "checkpoint")
    task = body.task
    if body.round_id is not None:
        round_ = fetch(session, Round, body.round_id, "round")
        if checkpoint.id not in (round_.checkpoint_in_id, round_.checkpoint_out_id):
            raise Conflict(
                f"checkpoint {checkpoint.id} is neither the checkpoint in nor out of round {round_.id}"
            )
        task = task or round_.lineage.experiment.task
    if task is None:
        raise unprocessable(("body", "task"), "name the task (or a round_id) to evaluate on")
    return _evaluate(lab, session, checkpoint, body, task, body.round_id)


@router.post(
    "/api/checkpoints/{checkpoint_id}/load",
    summary="Hot-load a checkpoint into the policy worker now (between episodes only)",
    response_model=CheckpointLoaded,
    responses={502: {"description": "the worker refused or could not be reached"}},
)
def load_checkpoint_into_worker(checkpoint_id: IdPath, session: SessionDep, lab: LabDep) -> CheckpointLoaded:
    checkpoint = fetch(session, Checkpoint, checkpoint_id, "checkpoint")
    if lab.checkpoint_loader is None:
        raise HTTPException(503, "no policy worker is configured on this server")
    running = running_episode_id(lab.db)
    if running is not None:
        raise Conflict(f"episode {running} is running; load the checkpoint between episodes")
    path = str(confine_checkpoint_path(checkpoint.path, lab.config.checkpoint_root_dirs))
    try:
        detail = lab.checkpoint_loader.load(path)
    except Exception as exc:
        raise HTTPException(502, f"the worker did not load {path}: {type(exc).__name__}: {exc}") from exc
    return CheckpointLoaded(checkpoint=CheckpointOut.model_validate(checkpoint), worker_detail=detail)


# ----------------------------------------------------------------------------- rounds


@router.get(
    "/api/lineages/{lineage_id}/rounds", summary="A lineage's rounds, in order", response_model=list[RoundOut]
)
def list_rounds(lineage_id: IdPath, session: SessionDep) -> list[Round]:
    return list(fetch(session, Lineage, lineage_id, "lineage").rounds)


@router.post(
    "/api/lineages/{lineage_id}/rounds",
    summary="Create the lineage's next round (round 0 needs a checkpoint in)",
    response_model=RoundOut,
    status_code=status.HTTP_201_CREATED,
)
def create_round(lineage_id: IdPath, body: RoundCreate, session: SessionDep) -> Round:
    lineage = fetch(session, Lineage, lineage_id, "lineage")
    previous = lineage.rounds[-1] if lineage.rounds else None
    if previous is not None and previous.status != RoundStatus.TRAINED:
        raise Conflict(
            f"round {previous.index} (id {previous.id}) is {previous.status.value}; "
            "fine-tune it before creating the next round"
        )
    if body.checkpoint_in_id is not None:
        checkpoint_in_id = fetch(session, Checkpoint, body.checkpoint_in_id, "checkpoint").id
    elif previous is not None and previous.checkpoint_out_id is not None:
        checkpoint_in_id = previous.checkpoint_out_id
    else:
        raise unprocessable(
            ("body", "checkpoint_in_id"),
            "round 0 needs checkpoint_in_id (register a base checkpoint with POST /api/checkpoints)",
        )
    round_ = Round(lineage_id=lineage.id, index=len(lineage.rounds), checkpoint_in_id=checkpoint_in_id)
    session.add(round_)
    session.commit()
    return round_


@router.get(
    "/api/rounds/{round_id}",
    summary="A round with its episodes, fine-tune job, checkpoints and evaluation results",
    response_model=RoundDetail,
)
def get_round(round_id: IdPath, session: SessionDep) -> RoundDetail:
    round_ = fetch(session, Round, round_id, "round")
    job = session.get(Job, round_.fine_tune_job_id) if round_.fine_tune_job_id is not None else None
    checkpoint_out = session.get(Checkpoint, round_.checkpoint_out_id) if round_.checkpoint_out_id else None
    return RoundDetail.model_validate(
        {
            **RoundOut.model_validate(round_).model_dump(),
            "episodes": [EpisodeOut.from_row(e) for e in round_.episodes],
            "checkpoint_in": CheckpointOut.model_validate(
                fetch(session, Checkpoint, round_.checkpoint_in_id, "checkpoint")
            ),
            "checkpoint_out": CheckpointOut.model_validate(checkpoint_out) if checkpoint_out else None,
            "fine_tune_job": JobOut.model_validate(job) if job else None,
        }
    )


@router.post(
    "/api/rounds/{round_id}/fine-tune",
    summary="Fine-tune on the lineage's aggregated data so far (IWR); poll the returned job",
    response_model=JobOut,
    status_code=status.HTTP_202_ACCEPTED,
)
def fine_tune_round(round_id: IdPath, body: FineTuneRequest, session: SessionDep, lab: LabDep) -> Job:
    round_ = fetch(session, Round, round_id, "round")
    job_id = start_fine_tune(lab, session, round_, num_steps=body.num_steps, hot_load=body.hot_load)
    job = fetch(session, Job, job_id, "job")
    session.commit()
    return job


@router.post(
    "/api/rounds/{round_id}/evaluate",
    summary="Evaluate the round's checkpoint out in simulation; results are stored on the round",
    response_model=JobOut,
    status_code=status.HTTP_202_ACCEPTED,
)
def evaluate_round(round_id: IdPath, body: EvaluationRequest, session: SessionDep, lab: LabDep) -> Job:
    round_ = fetch(session, Round, round_id, "round")
    if round_.checkpoint_out_id is None:
        raise Conflict(f"round {round_id} has no checkpoint out yet; fine-tune it first")
    checkpoint = fetch(session, Checkpoint, round_.checkpoint_out_id, "checkpoint")
    return _evaluate(lab, session, checkpoint, body, body.task or round_.lineage.experiment.task, round_.id)


@router.get(
    "/api/rounds/{round_id}/export.hdf5",
    summary="Export the round's trainable episodes to a robomimic-style HDF5 file",
    response_class=FileResponse,
    responses={200: {"content": {"application/x-hdf5": {}}}},
)
def export_round(
    round_id: IdPath, session: SessionDep, lab: LabDep, include_evaluation: bool = False
) -> FileResponse:
    round_ = fetch(session, Round, round_id, "round")
    lineage = round_.lineage
    out = lab.config.exports_dir / f"round-{round_id}.hdf5"
    attrs = {
        "experiment": lineage.experiment.name,
        "task": lineage.experiment.task,
        "lineage_mode": lineage.mode,
        "training_target": lineage.training_target,
        "round_index": round_.index,
    }
    export_episode_rows(round_.episodes, out, attrs=attrs, include_evaluation=include_evaluation)
    return FileResponse(out, media_type="application/x-hdf5", filename=out.name)


def _evaluate(
    lab: LabContext,
    session: Session,
    checkpoint: Checkpoint,
    body: EvaluationRequest,
    task: str,
    round_id: int | None,
) -> Job:
    job_id = start_evaluation(
        lab,
        session,
        checkpoint,
        task=task,
        n_rollouts=body.n_rollouts,
        seed=body.seed,
        max_ticks=body.max_ticks,
        round_id=round_id,
    )
    job = fetch(session, Job, job_id, "job")
    session.commit()
    return job
