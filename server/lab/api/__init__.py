"""The lab REST API: one router per resource. :data:`STAFF_ROUTERS` are all under ``/api`` and all
need the staff token; :data:`PARTICIPANT_ROUTERS` take a study participant's link token only
(``/api/participant/...``) or serve the participant page (``/study/{token}``), and reach no staff
data. :data:`LAB_ROUTERS` is both.

``server.lab.app`` includes :data:`LAB_ROUTERS` and keeps a ``server.lab.context.LabContext`` on
``app.state.lab`` (with ``app.state.auth = lab.auth``) and the station on ``app.state.station``.
Every input is checked by the shared validators of :mod:`server.lab.api.validation`; the
handlers of :mod:`server.lab.api.errors` answer what is left (database refusals) with a 4xx.
"""

from __future__ import annotations

from fastapi import APIRouter, FastAPI

from server.lab.api import episodes, experiments, jobs, participant, rounds, sessions, studies
from server.lab.api.errors import install_error_handlers

STAFF_ROUTERS: tuple[APIRouter, ...] = (
    experiments.router,
    rounds.router,
    episodes.router,
    jobs.router,
    sessions.router,
    studies.router,  # user studies (staff)
)
PARTICIPANT_ROUTERS: tuple[APIRouter, ...] = (
    participant.router,  # a participant's link token only
    participant.page_router,  # /study/{token}: the participant page
)
LAB_ROUTERS: tuple[APIRouter, ...] = STAFF_ROUTERS + PARTICIPANT_ROUTERS


def include_lab_routers(app: FastAPI) -> None:
    """The lab's routers and the exception handlers they rely on."""
    install_error_handlers(app)
    for router in LAB_ROUTERS:
        app.include_router(router)


__all__ = ["LAB_ROUTERS", "PARTICIPANT_ROUTERS", "STAFF_ROUTERS", "include_lab_routers"]
