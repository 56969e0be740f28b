"""Station endpoints: health, Prometheus metrics, state, mode switch, emergency stop, episodes.

``/healthz``, ``/metrics`` and ``/api/scene-view`` are open (probes, scrapers, the page);
everything under ``/api/station`` needs the staff token (``server.lab.auth.require_staff``: 401
without a token, 403 for an operator token). Bodies are validated like the lab's
(``server.lab.api.validation``: strict JSON, episode ids, seeds, metadata), so a malformed
request is a 422 and never reaches the recorder. Handlers never touch the robot: they call the
station, whose blocking methods run in the thread pool (FastAPI runs plain ``def`` handlers
there), and the loop carries them out.
"""

from __future__ import annotations

import dataclasses
import secrets
import time
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status
from pydantic import BaseModel, ConfigDict, Field

from server.core.arbitration import MODE_FROM_NAME, ArbitrationError
from server.core.episode_format import EpisodeSource
from server.lab.api.deps import station_http_error
from server.lab.api.validation import EpisodeId, Extras, ModeName, Name, Reason, Seed, ValidatedRoute
from server.lab.auth import require_staff
from server.station.station import Station, StationError

router = APIRouter(route_class=ValidatedRoute)
staff = APIRouter(
    prefix="/api/station",
    tags=["station"],
    dependencies=[Depends(require_staff)],
    route_class=ValidatedRoute,
)


def get_station(request: Request) -> Station:
    station: Station | None = getattr(request.app.state, "station", None)
    if station is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "no station is running on this server")
    return station


StationDep = Annotated[Station, Depends(get_station)]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class ModeIn(_In):
    mode: ModeName = Field(description="one of: " + ", ".join(sorted(MODE_FROM_NAME)))


class EpisodeStartIn(_In):
    episode_id: EpisodeId | None = Field(None, description="a unique file-name-safe id; generated if omitted")
    task: Name | None = None
    seed: Seed | None = None
    source: EpisodeSource = EpisodeSource.COLLECTION
    metadata: Extras = Field(default_factory=dict, description="extras for the episode file's header")


class EpisodeStopIn(_In):
    reason: Reason = "stopped"


class EpisodeSummaryOut(BaseModel):
    episode_id: str
    path: str
    n_ticks: int
    interrupted: bool
    reason: str
    policy_unavailable_ticks: int
    overruns: int
    success: bool | None
    highest_subtask: int | None


def _conflict(exc: Exception) -> HTTPException:
    return station_http_error(exc)


@router.get(
    "/healthz",
    tags=["station"],
    summary="Health: 200 ok, or 503 degraded with reasons (loop, policy worker, recorder, disk)",
)
def healthz(request: Request, response: Response) -> dict[str, Any]:
    station: Station | None = getattr(request.app.state, "station", None)
    if station is None:
        response.status_code = status.HTTP_503_SERVICE_UNAVAILABLE
        return {"status": "starting"}
    try:
        report = station.health()  # loop, policy worker, recorder and disk (server.station.health)
    except StationError:
        response.status_code = status.HTTP_503_SERVICE_UNAVAILABLE
        return {"status": "starting"}
    if not report.ok:
        response.status_code = status.HTTP_503_SERVICE_UNAVAILABLE
    return report.as_json()


@router.get("/metrics", tags=["station"], summary="Prometheus metrics")
def metrics(request: Request) -> Response:
    from server.station.metrics import CONTENT_TYPE

    registry = getattr(request.app.state, "metrics", None)
    if registry is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "metrics are not set up")
    return Response(registry.render(), media_type=CONTENT_TYPE)


@router.get("/api/scene-view", tags=["station"], summary="Where the 3D view (viser) is served")
def scene_view(request: Request) -> dict[str, Any]:
    view = getattr(request.app.state, "scene_view", None)
    if view is None:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, "no 3D view on this server (started without --scene-view)"
        )
    return {"url": view.url, "port": view.port}


@staff.get("", summary="The station's latest state snapshot")
def state(station: StationDep) -> dict[str, Any]:
    snapshot = station.snapshot()
    out = dataclasses.asdict(snapshot)
    out["policy_connected"] = station.broker.connected
    out["policy_error"] = station.broker.last_error
    return out


@staff.post("/mode", summary="Switch the arbitration mode (between episodes)")
def set_mode(body: ModeIn, station: StationDep) -> dict[str, str]:
    try:
        station.set_mode(body.mode)
    except ArbitrationError as exc:
        raise HTTPException(status.HTTP_400_BAD_REQUEST, str(exc)) from exc
    except StationError as exc:
        raise _conflict(exc) from exc
    return {"mode": body.mode}


@staff.post("/emergency-stop", summary="Emergency stop: hold the robot, end the episode, revoke the lease")
def emergency_stop(station: StationDep) -> dict[str, bool]:
    station.emergency_stop()
    return {"estopped": True}


@staff.post("/emergency-stop/clear", summary="Clear the emergency stop")
def clear_emergency_stop(station: StationDep) -> dict[str, bool]:
    try:
        station.clear_emergency_stop()
    except StationError as exc:
        raise _conflict(exc) from exc
    return {"estopped": False}


@staff.post("/lease/revoke", summary="Take the control lease away from the current operator")
def revoke_lease(station: StationDep) -> dict[str, str]:
    station.sessions.revoke()
    return {"controller": ""}


@staff.post("/episode/start", summary="Reset the robot and start recording an episode")
def start_episode(body: EpisodeStartIn, station: StationDep) -> dict[str, str]:
    episode_id = body.episode_id or time.strftime("ep-%Y%m%d-%H%M%S-") + secrets.token_hex(3)
    try:
        station.start_episode(
            episode_id=episode_id,
            task=body.task or station.config.operator.default_task,
            seed=body.seed,
            source=body.source,
            metadata=body.metadata,
        )
    except StationError as exc:
        raise _conflict(exc) from exc
    return {"episode_id": episode_id}


@staff.post("/episode/stop", summary="Stop and close the running episode", response_model=EpisodeSummaryOut)
def stop_episode(body: EpisodeStopIn, station: StationDep) -> EpisodeSummaryOut:
    try:
        summary = station.stop_episode(body.reason)
    except StationError as exc:
        raise _conflict(exc) from exc
    fields = dataclasses.asdict(summary)
    fields["path"] = str(summary.path)
    return EpisodeSummaryOut(**fields)


@staff.post("/episode/discard", summary="Stop the episode and mark it discarded (the file is kept)")
def discard_episode(station: StationDep) -> dict[str, str]:
    try:
        station.discard_episode()
    except StationError as exc:
        raise _conflict(exc) from exc
    return {"reason": "discarded"}


router.include_router(staff)
