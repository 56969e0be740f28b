"""``/api/studies``, ``/api/participants``, ``/api/trials``: the staff side of user studies.

Create a study (its design), add participants (each gets a link ``/study/<token>``, shown once)
with a counterbalanced schedule staff can override, watch it live, pause and resume, discard a
trial with a reason, exclude a participant with a reason, export everything
(docs/user-study.md). Staff token only.
"""

from __future__ import annotations

import dataclasses
import io
import math
import zipfile
from datetime import UTC, datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request, status
from fastapi.responses import Response
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.analysis.questionnaires import Questionnaire, QuestionnaireError, StudyItem
from server.lab.api.deps import LabRoute, get_lab, get_session
from server.lab.api.study_common import (
    ExportOut,
    LinkOut,
    LiveView,
    ParticipantCreate,
    ParticipantCreated,
    ParticipantOut,
    ReasonBody,
    ScheduleOverride,
    ScheduleSetOut,
    StudyCreate,
    StudyOut,
    TrialOut,
    study_service,
)
from server.lab.api.study_views import participant_out, schedule_out, study_out, trial_out
from server.lab.api.validation import IdPath, unprocessable
from server.lab.auth import require_staff
from server.lab.context import LabContext
from server.lab.db import Conflict, fetch
from server.lab.study.design import PolicyChoice, StudyDesign
from server.lab.study.export import export_study
from server.lab.study.models import Study, StudyParticipant, TrialRow
from server.lab.study.progress import current_set, running_trial
from server.lab.study.schedule import PracticePlan
from server.lab.study.service import StudyService

router = APIRouter(tags=["studies"], dependencies=[Depends(require_staff)], route_class=LabRoute)
SessionDep = Annotated[Session, Depends(get_session)]
ServiceDep = Annotated[StudyService, Depends(study_service)]
LabDep = Annotated[LabContext, Depends(get_lab)]


def _design(body: StudyCreate) -> StudyDesign:
    try:
        questionnaire = Questionnaire(
            tlx=body.questionnaire.tlx,
            likert_scales=tuple(body.questionnaire.likert_scales),
            items=tuple(StudyItem(**i.model_dump()) for i in body.questionnaire.items),
        )
        return StudyDesign(
            task=body.task,
            methods=tuple(body.methods),
            policies=tuple(PolicyChoice(p.label, p.checkpoint_id) for p in body.policies),
            trials_per_set=body.trials_per_set,
            practice=PracticePlan(**body.practice.model_dump()),
            questionnaire=questionnaire,
            blinded=body.blinded,
            seed=body.seed,
            trial_timeout_s=body.trial_timeout_s,
            consent_text=body.consent_text,
            consent_version=body.consent_version,
        )
    except (ValueError, QuestionnaireError) as exc:
        raise unprocessable(("body",), str(exc)) from exc


@router.post(
    "/api/studies", summary="Create a study", response_model=StudyOut, status_code=status.HTTP_201_CREATED
)
def create_study(body: StudyCreate, service: ServiceDep, session: SessionDep) -> StudyOut:
    if session.scalars(select(Study).where(Study.name == body.name)).first() is not None:
        raise Conflict(f"a study named {body.name!r} exists")
    study_id = service.create_study(body.name, _design(body))
    return study_out(fetch(session, Study, study_id, "study"))


@router.get("/api/studies", summary="List studies", response_model=list[StudyOut])
def list_studies(session: SessionDep) -> list[StudyOut]:
    return [study_out(s) for s in session.scalars(select(Study).order_by(Study.id))]


@router.get("/api/studies/{study_id}", summary="One study", response_model=StudyOut)
def get_study(study_id: IdPath, session: SessionDep) -> StudyOut:
    return study_out(fetch(session, Study, study_id, "study"))


@router.get("/api/studies/{study_id}/questionnaire", summary="The study's questionnaire definition")
def get_questionnaire(study_id: IdPath, session: SessionDep) -> dict[str, Any]:
    return StudyDesign.from_json(fetch(session, Study, study_id, "study").design).questionnaire.spec()


def _created(session: Session, participant_id: int, token: str) -> ParticipantCreated:
    out = participant_out(fetch(session, StudyParticipant, participant_id, "participant"))
    return ParticipantCreated(**out.model_dump(), token=token, link=f"/study/{token}")


@router.post(
    "/api/studies/{study_id}/participants",
    summary="Add a participant (their link is shown once)",
    response_model=ParticipantCreated,
    status_code=status.HTTP_201_CREATED,
)
def add_participant(
    study_id: IdPath, body: ParticipantCreate, service: ServiceDep, session: SessionDep
) -> ParticipantCreated:
    participant_id, token = service.add_participant(study_id, body.pseudonym)
    return _created(session, participant_id, token)


@router.get(
    "/api/studies/{study_id}/participants",
    summary="A study's participants",
    response_model=list[ParticipantOut],
)
def list_participants(study_id: IdPath, session: SessionDep) -> list[ParticipantOut]:
    return [participant_out(p) for p in fetch(session, Study, study_id, "study").participants]


@router.get("/api/participants/{participant_id}", summary="One participant", response_model=ParticipantOut)
def get_participant(participant_id: IdPath, session: SessionDep) -> ParticipantOut:
    return participant_out(fetch(session, StudyParticipant, participant_id, "participant"))


@router.post(
    "/api/participants/{participant_id}/link",
    summary="A new link (the old one stops working)",
    response_model=ParticipantCreated,
)
def new_link(participant_id: IdPath, service: ServiceDep, session: SessionDep) -> ParticipantCreated:
    token = service.new_link(participant_id)
    return _created(session, participant_id, token)


@router.get(
    "/api/participants/{participant_id}/schedule",
    summary="A participant's schedule",
    response_model=list[ScheduleSetOut],
)
def get_schedule(participant_id: IdPath, session: SessionDep) -> list[ScheduleSetOut]:
    p = fetch(session, StudyParticipant, participant_id, "participant")
    return [schedule_out(p, s) for s in p.sets]


@router.put(
    "/api/participants/{participant_id}/schedule",
    summary="Override the trial-set order",
    response_model=list[ScheduleSetOut],
)
def override_schedule(
    participant_id: IdPath, body: ScheduleOverride, service: ServiceDep, session: SessionDep
) -> list[ScheduleSetOut]:
    try:
        service.override_schedule(participant_id, body.order)
    except ValueError as exc:
        raise unprocessable(("body", "order"), str(exc)) from exc
    p = fetch(session, StudyParticipant, participant_id, "participant")
    session.refresh(p)
    return [schedule_out(p, s) for s in p.sets]


@router.post(
    "/api/participants/{participant_id}/exclude",
    summary="Exclude a participant, with a reason",
    response_model=ParticipantOut,
)
def exclude(
    participant_id: IdPath, body: ReasonBody, service: ServiceDep, session: SessionDep
) -> ParticipantOut:
    service.exclude(participant_id, body.reason)
    return participant_out(fetch(session, StudyParticipant, participant_id, "participant"))


@router.post(
    "/api/studies/{study_id}/pause",
    summary="Pause: a running trial is discarded and redone later",
    response_model=StudyOut,
)
def pause(study_id: IdPath, service: ServiceDep, session: SessionDep) -> StudyOut:
    service.set_paused(study_id, True)
    return study_out(fetch(session, Study, study_id, "study"))


@router.post("/api/studies/{study_id}/resume", summary="Resume a paused study", response_model=StudyOut)
def resume(study_id: IdPath, service: ServiceDep, session: SessionDep) -> StudyOut:
    service.set_paused(study_id, False)
    return study_out(fetch(session, Study, study_id, "study"))


@router.get("/api/studies/{study_id}/trials", summary="A study's trials", response_model=list[TrialOut])
def list_trials(study_id: IdPath, session: SessionDep) -> list[TrialOut]:
    study = fetch(session, Study, study_id, "study")
    return [trial_out(t) for p in study.participants for t in p.trials]


@router.post(
    "/api/trials/{trial_id}/discard",
    summary="Discard a trial with a reason (its file is kept)",
    response_model=TrialOut,
)
def discard_trial(trial_id: IdPath, body: ReasonBody, service: ServiceDep, session: SessionDep) -> TrialOut:
    service.discard_trial(trial_id, body.reason)
    return trial_out(fetch(session, TrialRow, trial_id, "trial"))


@router.get(
    "/api/studies/{study_id}/live",
    summary="Who is on the station, where, alpha and link",
    response_model=LiveView,
)
def live(study_id: IdPath, request: Request, service: ServiceDep, session: SessionDep) -> LiveView:
    service.expire_trials()
    study = fetch(session, Study, study_id, "study")
    holder = service.holder_pseudonym()
    participant = next((p for p in study.participants if p.pseudonym == holder), None)
    trial = running_trial(participant) if participant is not None else None
    current = current_set(participant) if participant is not None else None
    station = getattr(request.app.state, "station", None)
    snapshot: Any = None
    if station is not None:
        try:
            snapshot = station.snapshot()
        except Exception:  # no snapshot yet
            snapshot = None
    return LiveView(
        study_id=study.id,
        status=study.status.value,
        station_holder=holder,
        participant=participant_out(participant) if participant is not None else None,
        set=schedule_out(participant, current) if participant is not None and current is not None else None,
        trial=trial_out(trial) if trial is not None else None,
        alpha=list(getattr(snapshot, "alpha", ())),
        group_names=list(getattr(snapshot, "group_names", ())),
        intervening=list(getattr(snapshot, "intervening", ())),
        episode_id=str(getattr(snapshot, "episode_id", "")),
        mode=str(getattr(snapshot, "mode", "")),
        link=_link(station, holder),
    )


def _link(station: Any, label: str | None) -> LinkOut:
    """The holder's link quality from the station's operator sessions, when it reports any."""
    sessions = getattr(station, "sessions", None)
    if sessions is None or label is None:
        return LinkOut()
    connected = sessions.controller_label() == label
    qualities = getattr(sessions, "link_qualities", None)
    if not callable(qualities):
        return LinkOut(connected=connected)
    for quality in qualities():
        values: dict[str, Any] = (
            dataclasses.asdict(quality)
            if dataclasses.is_dataclass(quality) and not isinstance(quality, type)
            else dict(vars(quality))
        )
        if values.get("label") == label:
            return LinkOut(
                connected=connected,
                **{k: _ms(values.get(k)) for k in ("rtt_ms", "input_age_ms", "frame_delay_ms")},
            )
    return LinkOut(connected=connected)


def _ms(value: Any) -> float | None:
    return float(value) if isinstance(value, int | float) and math.isfinite(value) else None


@router.post(
    "/api/studies/{study_id}/export", summary="Export the study into a new folder", response_model=ExportOut
)
def export(study_id: IdPath, session: SessionDep, lab: LabDep) -> ExportOut:
    study = fetch(session, Study, study_id, "study")
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S%fZ")
    out_dir = lab.config.exports_dir / f"study-{study.id}-{stamp}"
    spec = StudyDesign.from_json(study.design).questionnaire.spec()
    files = export_study(session, study_id, out_dir, spec)
    return ExportOut(directory=str(out_dir), files=files)


@router.get(
    "/api/studies/{study_id}/export.zip",
    summary="The export as one zip",
    response_class=Response,
    responses={200: {"content": {"application/zip": {}}}},
)
def export_zip(study_id: IdPath, session: SessionDep, lab: LabDep) -> Response:
    result = export(study_id, session, lab)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name in result.files:
            archive.write(f"{result.directory}/{name}", name)
    headers = {"Content-Disposition": f'attachment; filename="study-{study_id}.zip"'}
    return Response(buffer.getvalue(), media_type="application/zip", headers=headers)


__all__ = ["HTTPException", "router"]
