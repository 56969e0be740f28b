"""``/api/sessions``: operator session links (create with an expiry, list, revoke)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, status
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.lab.api.deps import LabRoute, get_lab, get_session
from server.lab.api.schemas import SessionCreate, SessionCreated, SessionOut
from server.lab.api.validation import SessionIdPath
from server.lab.auth import require_staff
from server.lab.context import LabContext
from server.lab.db import OperatorSession, fetch

router = APIRouter(
    prefix="/api/sessions",
    tags=["operator sessions"],
    dependencies=[Depends(require_staff)],
    route_class=LabRoute,
)
SessionDep = Annotated[Session, Depends(get_session)]
LabDep = Annotated[LabContext, Depends(get_lab)]


def _out(lab: LabContext, row: OperatorSession) -> SessionOut:
    out = SessionOut.model_validate(row)
    out.active = lab.auth.is_active(row)
    return out


@router.post(
    "",
    summary="Create an operator link for one station, valid for ttl_s seconds (the token is shown once)",
    response_model=SessionCreated,
    status_code=status.HTTP_201_CREATED,
)
def create_session(body: SessionCreate, lab: LabDep) -> SessionCreated:
    created = lab.auth.create_operator_session(body.station or lab.config.station_id, body.ttl_s, body.label)
    return SessionCreated(
        id=created.session_id,
        token=created.token,
        link=created.link,
        label=created.label,
        station=created.station,
        expires_at=created.expires_at,
    )


@router.get(
    "", summary="List operator sessions (tokens are never shown again)", response_model=list[SessionOut]
)
def list_sessions(session: SessionDep, lab: LabDep, active_only: bool = False) -> list[SessionOut]:
    rows = [
        _out(lab, r) for r in session.scalars(select(OperatorSession).order_by(OperatorSession.created_at))
    ]
    return [r for r in rows if r.active] if active_only else rows


@router.get("/{session_id}", summary="One operator session", response_model=SessionOut)
def get_session_link(session_id: SessionIdPath, session: SessionDep, lab: LabDep) -> SessionOut:
    return _out(lab, fetch(session, OperatorSession, session_id, "operator session"))


@router.delete(
    "/{session_id}",
    summary="Revoke an operator session now (idempotent); its token stops working",
    response_model=SessionOut,
)
def revoke_session(session_id: SessionIdPath, lab: LabDep) -> SessionOut:
    return _out(lab, lab.auth.revoke(session_id))
