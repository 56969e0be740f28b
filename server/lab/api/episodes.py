"""``/api/episodes``: start, stop and discard collection episodes through the station; list,
label and download them. Discarding keeps the file (its footer says "discarded"); nothing here
deletes recorded data.
"""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Query, status
from fastapi.responses import FileResponse
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.core.episode_format import EpisodeSource
from server.core.episode_metadata import (
    EXPERIMENT,
    EXPERIMENT_ID,
    OPERATOR,
    OPERATOR_SESSION_ID,
    ROUND_ID,
    TRAINING_TARGET,
    provenance,
)
from server.lab.api.deps import (
    LabRoute,
    StationControl,
    file_path_or_404,
    get_optional_station,
    get_session,
    get_station,
    station_http_error,
)
from server.lab.api.schemas import EpisodeLabel, EpisodeOut, EpisodeStart
from server.lab.api.validation import EpisodeIdPath, IdPath, IdQuery, OffsetQuery, unprocessable
from server.lab.auth import require_staff
from server.lab.db import (
    Conflict,
    EpisodeRow,
    EpisodeStatus,
    OperatorSession,
    Round,
    RoundStatus,
    fetch,
    utc_now,
)
from server.station.station import RecorderUnavailable, StationInputError

router = APIRouter(tags=["episodes"], dependencies=[Depends(require_staff)], route_class=LabRoute)
SessionDep = Annotated[Session, Depends(get_session)]
StationDep = Annotated[StationControl, Depends(get_station)]
OptionalStationDep = Annotated[StationControl | None, Depends(get_optional_station)]
COLLECTING_STATUSES = (RoundStatus.COLLECTING, RoundStatus.FAILED)


def _running(session: Session) -> EpisodeRow | None:
    return session.scalars(select(EpisodeRow).where(EpisodeRow.status == EpisodeStatus.RUNNING)).first()


@router.post(
    "/api/rounds/{round_id}/episodes",
    summary="Start a collection episode of this round on the station (sets the lineage's mode)",
    response_model=EpisodeOut,
    status_code=status.HTTP_201_CREATED,
)
def start_episode(
    round_id: IdPath, body: EpisodeStart, session: SessionDep, station: StationDep
) -> EpisodeOut:
    round_ = fetch(session, Round, round_id, "round")
    if round_.status not in COLLECTING_STATUSES:
        raise Conflict(f"round {round_id} is {round_.status.value}; collect in the lineage's newest round")
    running = _running(session)
    if running is not None:
        raise Conflict(f"episode {running.id} is running; stop or discard it first")
    operator_label: str | None = None
    if body.operator_session_id is not None:
        operator = fetch(session, OperatorSession, body.operator_session_id, "operator session")
        if operator.revoked_at is not None or operator.expires_at <= utc_now():
            raise Conflict(f"operator session {operator.id} is expired or revoked")
        operator_label = operator.label or None
    lineage = round_.lineage
    experiment = lineage.experiment
    episode_id = f"r{round_.id}-{uuid.uuid4().hex[:12]}"
    row = EpisodeRow(
        id=episode_id,
        round_id=round_.id,
        source=EpisodeSource.COLLECTION.value,
        mode=lineage.mode,
        seed=body.seed,
        operator_session_id=body.operator_session_id,
    )
    session.add(row)
    session.commit()  # the intent is recorded before the robot moves; no lock held during the call
    # The operator link's label is the participant unless the caller's metadata names one; the
    # database's round and lineage override whatever the caller wrote (server.core.episode_metadata).
    metadata = {
        **provenance(participant=operator_label, more={OPERATOR: operator_label}),
        **body.metadata,
        **provenance(
            round_index=round_.index + 1,  # the lab's 0-based index -> the analysis' round
            lineage=lineage.id,
            more={
                EXPERIMENT_ID: experiment.id,
                EXPERIMENT: experiment.name,
                TRAINING_TARGET: lineage.training_target,
                ROUND_ID: round_.id,
                OPERATOR_SESSION_ID: body.operator_session_id,
            },
        ),
    }
    try:
        station.set_mode(lineage.mode)
        station.set_training_target(lineage.training_target)
        station.start_episode(
            episode_id=episode_id,
            task=experiment.task,
            seed=body.seed,
            source=EpisodeSource.COLLECTION,
            metadata=metadata,
        )
    except (StationInputError, RecorderUnavailable) as exc:  # a bad value; the recorder is down
        session.delete(row)  # nothing was recorded
        session.commit()
        raise station_http_error(exc) from exc
    except (RuntimeError, ValueError) as exc:  # StationError (busy, not started, no answer), bad mode
        session.delete(row)  # nothing was recorded
        session.commit()
        raise Conflict(f"the station refused to start the episode: {exc}") from exc
    session.refresh(row)
    row.path = row.path or _station_path(station, episode_id)
    session.commit()
    return EpisodeOut.from_row(row)


@router.get("/api/episodes", summary="List episodes, filtered", response_model=list[EpisodeOut])
def list_episodes(
    session: SessionDep,
    round_id: IdQuery = None,
    status_: Annotated[EpisodeStatus | None, Query(alias="status")] = None,
    source: EpisodeSource | None = None,
    success: bool | None = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: OffsetQuery = 0,
) -> list[EpisodeOut]:
    query = select(EpisodeRow)
    if round_id is not None:
        query = query.where(EpisodeRow.round_id == round_id)
    if status_ is not None:
        query = query.where(EpisodeRow.status == status_)
    if source is not None:
        query = query.where(EpisodeRow.source == source.value)
    if success is not None:
        query = query.where(EpisodeRow.success.is_(success))
    rows = session.scalars(query.order_by(EpisodeRow.started_at, EpisodeRow.id).limit(limit).offset(offset))
    return [EpisodeOut.from_row(r) for r in rows]


@router.get("/api/episodes/{episode_id}", summary="One episode", response_model=EpisodeOut)
def get_episode(episode_id: EpisodeIdPath, session: SessionDep) -> EpisodeOut:
    return EpisodeOut.from_row(fetch(session, EpisodeRow, episode_id, "episode"))


@router.post("/api/episodes/{episode_id}/stop", summary="Stop the running episode", response_model=EpisodeOut)
def stop_episode(episode_id: EpisodeIdPath, session: SessionDep, station: StationDep) -> EpisodeOut:
    row = fetch(session, EpisodeRow, episode_id, "episode")
    if row.status != EpisodeStatus.RUNNING:
        raise Conflict(f"episode {episode_id} is {row.status.value}, not running")
    session.commit()  # hold no transaction while the station (and its listeners) work
    try:
        summary = station.stop_episode(reason="stopped")
    except RuntimeError as exc:
        raise Conflict(f"the station could not stop the episode: {exc}") from exc
    row.status = EpisodeStatus.INTERRUPTED if summary.interrupted else EpisodeStatus.COMPLETE
    if getattr(summary, "failed", False):  # the recorder failed it: n_ticks are what the file holds
        row.status = EpisodeStatus.FAILED
    row.path = str(summary.path)
    row.n_ticks = int(summary.n_ticks)
    row.end_reason = summary.reason
    row.ended_at = utc_now()
    success = getattr(summary, "success", None)
    highest = getattr(summary, "highest_subtask", None)
    if row.success is None and success is not None:
        row.success = bool(success)
    if row.highest_subtask is None and highest is not None:
        row.highest_subtask = int(highest)
    session.commit()
    return EpisodeOut.from_row(row)


@router.post(
    "/api/episodes/{episode_id}/discard",
    summary="Discard an episode: excluded from training and export, its file is kept",
    response_model=EpisodeOut,
)
def discard_episode(
    episode_id: EpisodeIdPath, session: SessionDep, station: OptionalStationDep
) -> EpisodeOut:
    row = fetch(session, EpisodeRow, episode_id, "episode")
    if row.status == EpisodeStatus.DISCARDED:
        raise Conflict(f"episode {episode_id} is already discarded")
    if row.status == EpisodeStatus.RUNNING:
        if station is None:
            raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "no station is running on this server")
        session.commit()  # hold no transaction while the station (and its listeners) work
        try:
            station.discard_episode()
        except RuntimeError as exc:
            raise Conflict(f"the station could not discard the episode: {exc}") from exc
        row.ended_at = utc_now()
        row.path = row.path or _station_path(station, episode_id)
    row.status = EpisodeStatus.DISCARDED
    row.end_reason = "discarded"
    session.commit()
    return EpisodeOut.from_row(row)


def _station_path(station: StationControl, episode_id: str) -> str | None:
    """Where a real station's recorder keeps the episode (stand-ins may not say)."""
    recorder = getattr(station, "recorder", None)
    path_for = getattr(recorder, "path_for", None)
    return str(path_for(episode_id)) if callable(path_for) else None


@router.put(
    "/api/episodes/{episode_id}/label",
    summary="Label success and the highest subtask reached (0..n_subtasks)",
    response_model=EpisodeOut,
)
def label_episode(episode_id: EpisodeIdPath, body: EpisodeLabel, session: SessionDep) -> EpisodeOut:
    row = fetch(session, EpisodeRow, episode_id, "episode")
    if row.status == EpisodeStatus.RUNNING:
        raise Conflict(f"episode {episode_id} is still running; stop it before labelling")
    n_subtasks = row.round.lineage.experiment.n_subtasks if row.round is not None else None
    if n_subtasks is not None and body.highest_subtask > n_subtasks:
        raise unprocessable(
            ("body", "highest_subtask"),
            f"highest_subtask must be in 0..{n_subtasks} for this experiment, got {body.highest_subtask}",
        )
    row.success = body.success
    row.highest_subtask = body.highest_subtask
    session.commit()
    return EpisodeOut.from_row(row)


@router.get(
    "/api/episodes/{episode_id}/file",
    summary="Download the episode file (server.core.episode_format)",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}},
)
def download_episode(episode_id: EpisodeIdPath, session: SessionDep) -> FileResponse:
    row = fetch(session, EpisodeRow, episode_id, "episode")
    if row.status == EpisodeStatus.RUNNING:
        raise Conflict(f"episode {episode_id} is still being recorded; stop it first")
    path = file_path_or_404(row.path, f"episode {episode_id}")
    return FileResponse(path, media_type="application/octet-stream", filename=path.name)
