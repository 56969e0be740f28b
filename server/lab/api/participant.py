"""``/api/participant/*``: what a participant's link token may do (docs/user-study.md).

The token (``Authorization: Bearer <participant token>``) names one participant; every route
answers about that participant only, and the token is refused (401) everywhere else: it is
neither the staff token nor an operator session. ``/study/{token}`` serves the participant page.
"""

from __future__ import annotations

import importlib.resources
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends, HTTPException, Request, status
from fastapi.responses import FileResponse

from server.analysis.questionnaires import QuestionnaireError, score_answers
from server.lab.api.deps import LabRoute
from server.lab.api.study_common import (
    ConsentIn,
    DeviceIn,
    OperatorLinkOut,
    ParticipantState,
    ParticipantTrial,
    StopIn,
    study_service,
)
from server.lab.api.study_views import participant_state, participant_trial
from server.lab.api.validation import IdPath, unprocessable
from server.lab.auth import bearer_token
from server.lab.db import fetch
from server.lab.study.design import StudyDesign
from server.lab.study.models import ScoreRow, StudyParticipant, TrialRow
from server.lab.study.progress import Step, step_of
from server.lab.study.service import StationBusy, StudyService

router = APIRouter(prefix="/api/participant", tags=["study participant"], route_class=LabRoute)
page_router = APIRouter(tags=["study participant"])
ServiceDep = Annotated[StudyService, Depends(study_service)]


def participant_id(request: Request, service: ServiceDep) -> int:
    """The participant behind the bearer token (401 for anything else)."""
    token = bearer_token(request)
    if token is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED, "participant token required: Authorization: Bearer <token>"
        )
    with service.db.session() as session:
        participant = service.participant_for_token(session, token)
        if participant is None:
            raise HTTPException(status.HTTP_401_UNAUTHORIZED, "unknown participant link; ask the study staff")
        pid = participant.id
    service.touch(pid)
    return pid


MeDep = Annotated[int, Depends(participant_id)]


@contextmanager
def _busy_is_409() -> Iterator[None]:
    try:
        yield
    except StationBusy as exc:
        detail = {"code": "station_busy", "message": str(exc), "retry_after_s": exc.retry_after_s}
        raise HTTPException(status.HTTP_409_CONFLICT, detail, headers={"Retry-After": "90"}) from exc
    except QuestionnaireError as exc:
        raise unprocessable(("body",), str(exc)) from exc
    except ValueError as exc:
        raise unprocessable(("body",), str(exc)) from exc


def _state(service: StudyService, pid: int) -> ParticipantState:
    with service.db.session() as session:
        participant = fetch(session, StudyParticipant, pid, "participant")
        scores = {}
        if step_of(participant) is Step.DONE or participant.sets:
            rows = session.query(ScoreRow).filter(ScoreRow.participant_id == pid).all()
            scores = {f"{r.set_position}:{r.measure}": r.value for r in rows}
        return participant_state(participant, service.busy_for(pid), scores)


@router.get(
    "/state",
    summary="Where the participant stands (the page renders from this)",
    response_model=ParticipantState,
)
def get_state(me: MeDep, service: ServiceDep) -> ParticipantState:
    return _state(service, me)


@router.post(
    "/consent", summary="Consent (with the text's version) and demographics", response_model=ParticipantState
)
def consent(body: ConsentIn, me: MeDep, service: ServiceDep) -> ParticipantState:
    if not body.agree:
        raise unprocessable(("body", "agree"), "consent must be given (agree: true) to take part")
    with _busy_is_409():
        service.consent(me, body.consent_version, body.demographics.model_dump(mode="json"))
    return _state(service, me)


@router.post(
    "/device", summary="The input device chosen in the device check", response_model=ParticipantState
)
def device(body: DeviceIn, me: MeDep, service: ServiceDep) -> ParticipantState:
    service.choose_device(me, body.device.value)
    return _state(service, me)


@router.post(
    "/session",
    summary="An operator websocket link for this participant (409 station busy)",
    response_model=OperatorLinkOut,
)
def operator_session(me: MeDep, service: ServiceDep) -> OperatorLinkOut:
    with _busy_is_409():
        link = service.operator_link(me)
    return OperatorLinkOut(token=link.token, ws_url=link.ws_url, expires_at=link.expires_at)


@router.post("/practice/finish", summary="End device practice", response_model=ParticipantState)
def finish_practice(me: MeDep, service: ServiceDep) -> ParticipantState:
    service.finish_practice(me)
    return _state(service, me)


@router.post(
    "/trials",
    summary="Start the next trial of the current set (409 station busy)",
    response_model=ParticipantTrial,
    status_code=status.HTTP_201_CREATED,
)
def start_trial(me: MeDep, service: ServiceDep) -> ParticipantTrial:
    with _busy_is_409():
        trial_id = service.start_trial(me)
    with service.db.session() as session:
        return participant_trial(fetch(session, TrialRow, trial_id, "trial"))


@router.post("/trials/{trial_id}/stop", summary="End the running trial", response_model=ParticipantTrial)
def stop_trial(trial_id: IdPath, body: StopIn, me: MeDep, service: ServiceDep) -> ParticipantTrial:
    service.stop_trial(me, trial_id, body.outcome)
    with service.db.session() as session:
        return participant_trial(fetch(session, TrialRow, trial_id, "trial"))


@router.get("/questionnaire", summary="The questionnaire to answer now")
def questionnaire(me: MeDep, service: ServiceDep) -> dict[str, Any]:
    with service.db.session() as session:
        participant = fetch(session, StudyParticipant, me, "participant")
        if step_of(participant) is not Step.QUESTIONNAIRE:
            raise HTTPException(
                status.HTTP_409_CONFLICT, f"no questionnaire at step {step_of(participant).value}"
            )
        return StudyDesign.from_json(participant.study.design).questionnaire.spec()


@router.post(
    "/questionnaire", summary="Answer the questionnaire of the finished set", response_model=ParticipantState
)
def answer(me: MeDep, service: ServiceDep, body: Annotated[dict[str, Any], Body()]) -> ParticipantState:
    with service.db.session() as session:
        design = StudyDesign.from_json(fetch(session, StudyParticipant, me, "participant").study.design)
    with _busy_is_409():
        scored = score_answers(design.questionnaire, body)
        service.submit_answers(me, scored.rows, scored.scores)
    return _state(service, me)


def _page() -> Path:
    return Path(str(importlib.resources.files("web_client") / "static" / "participant.html"))


@page_router.get(
    "/study/{token}", summary="The participant page (the token is read by the page)", include_in_schema=False
)
def participant_page(token: str) -> FileResponse:
    page = _page()
    if not page.is_file():
        raise HTTPException(
            status.HTTP_404_NOT_FOUND,
            "the participant page is not installed (web_client/static/participant.html)",
        )
    return FileResponse(
        page, media_type="text/html", headers={"Cache-Control": "no-store", "Referrer-Policy": "no-referrer"}
    )
