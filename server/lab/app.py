"""The FastAPI app factory: the composition root of the HTTP service around one station.

``create_app(settings, station_factory)`` builds the app; its lifespan creates everything and
keeps it on ``app.state`` (no module globals): ``metrics`` (:class:`~server.station.metrics.LoopMetrics`),
``lab`` and ``auth`` (the lab services of ``server.lab.context``, when present), ``station`` (started
here, closed on shutdown), ``scene_view`` (``server.lab.arm_scene``, when enabled) and
``camera_stream`` (``server.lab.camera_stream``, when the station has cameras). Routers:
``server.lab.api.station`` (health, metrics, station control), ``server.lab.api.operator_ws``,
``server.lab.api.cameras`` (the page's camera views), then
``server.lab.api.LAB_ROUTERS`` (the lab's REST API). The exception handlers of
``server.lab.api.errors`` answer validation and database errors with a 4xx and a reason. The
operator page (``web_client/static``) is mounted at ``/`` last.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.resources
import logging
import pkgutil
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from server.lab.api.errors import install_error_handlers
from server.lab.camera_stream import CameraJpegEncoder
from server.station.loop_types import TickObserver
from server.station.metrics import LoopMetrics
from server.station.recorder import EpisodeEvent
from server.station.settings import ServerSettings
from server.station.station import Station

log = logging.getLogger(__name__)

StationFactory = Callable[[TickObserver], Station]
_OWN_ROUTERS = (
    "server.lab.api.station",
    "server.lab.api.operator_ws",
    "server.lab.api.cameras",
    "server.lab.api.operator_links",
)
_NOT_ROUTERS = (
    "server.lab.api.deps",
    "server.lab.api.schemas",
    "server.lab.api.validation",
    "server.lab.api.errors",
)


def static_dir(settings: ServerSettings) -> Path:
    if settings.static_dir is not None:
        return settings.static_dir
    return Path(str(importlib.resources.files("web_client") / "static"))


def _routers() -> list[Any]:
    """Ours, then the lab's ``server.lab.api.LAB_ROUTERS`` (or every other module with a ``router``)."""
    routers = [importlib.import_module(name).router for name in _OWN_ROUTERS]
    package = importlib.import_module("server.lab.api")
    lab_routers = getattr(package, "LAB_ROUTERS", None)
    if lab_routers is not None:
        return routers + list(lab_routers)
    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda i: i.name):
        name = f"server.lab.api.{info.name}"
        if name in _OWN_ROUTERS or name in _NOT_ROUTERS:
            continue
        module = importlib.import_module(name)
        if hasattr(module, "router"):
            routers.append(module.router)
    return routers


def _open_lab(
    settings: ServerSettings, station_id: str, worker_url: str | None, worker_api_key: str | None
) -> Any:
    try:
        from server.lab.context import LabConfig, LabContext
    except ModuleNotFoundError as exc:  # the lab services are optional for a bare station
        log.warning("lab services unavailable (%s): staff REST API limited to the station", exc)
        return None
    config = LabConfig(
        var_dir=settings.var_dir,
        staff_token=settings.staff_token,
        station_id=station_id,
        worker_url=worker_url,
        worker_api_key=worker_api_key or "",
        checkpoint_roots=settings.checkpoint_roots,
    )
    return LabContext.open(config)


def _start_scene_view(settings: ServerSettings, station: Station) -> Any:
    """The simulator's scene or the real arm (``server.lab.arm_scene``); None if nothing to draw."""
    from server.lab.arm_scene import start_scene_view
    from server.lab.scene_view import SceneViewConfig

    return start_scene_view(station, SceneViewConfig(host=settings.host, port=settings.scene_view_port))


def _start_camera_stream(station: Station) -> CameraJpegEncoder | None:
    """The page's camera views (``/ws/cameras``), encoded on their own thread; None without cameras."""
    if station.cameras is None:
        return None
    encoder = CameraJpegEncoder(station.cameras)
    encoder.start()
    return encoder


def create_app(
    settings: ServerSettings,
    station_factory: StationFactory,
    *,
    auth: Any = None,
    worker_url: str | None = None,
    worker_api_key: str | None = None,
) -> FastAPI:
    """The app. ``auth`` (an object with ``verify_staff``/``verify_operator``) overrides the lab's;
    ``worker_api_key`` is what the lab's hot-loader sends the worker at ``worker_url``."""

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        metrics = LoopMetrics()
        app.state.metrics = metrics
        station = station_factory(metrics)
        metrics.watch_recorder(station.recorder.health)
        lab = (
            _open_lab(settings, station.config.station_id, worker_url, worker_api_key)
            if auth is None
            else None
        )
        app.state.lab = lab
        app.state.auth = auth if auth is not None else (lab.auth if lab is not None else None)
        listener = getattr(lab, "on_episode_event", None)
        if callable(listener):
            station.add_episode_listener(listener)
        station.add_episode_listener(_log_event)
        station.start()
        app.state.station = station
        app.state.scene_view = _start_scene_view(settings, station) if settings.scene_view else None
        app.state.camera_stream = _start_camera_stream(station)
        app.state.ready = True
        try:
            yield
        finally:
            app.state.ready = False
            app.state.station = None
            if app.state.scene_view is not None:
                app.state.scene_view.close()
            if app.state.camera_stream is not None:
                app.state.camera_stream.close()
            station.close()
            if lab is not None:
                lab.close()

    app = FastAPI(
        title="blendagger",
        summary="Blended shared-control teleoperation and DAgger data collection",
        lifespan=lifespan,
    )
    install_error_handlers(app)
    for router in _routers():
        app.include_router(router)
    static = static_dir(settings)
    if static.is_dir():
        app.mount("/", StaticFiles(directory=static, html=True), name="web_client")
    return app


def _log_event(event: EpisodeEvent) -> None:
    log.info(
        "episode %s %s (%d ticks, %s): %s",
        event.episode_id,
        event.kind,
        event.n_ticks,
        event.reason,
        event.path,
    )
