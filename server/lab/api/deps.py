"""Dependencies shared by the lab routers: the lab context, a database session, the station.

Everything is read from ``request.app.state`` (set up by the app's lifespan), never from module
globals; tests override :func:`get_optional_station` (or set ``app.state.station``). ``LabRoute`` turns
the lab's domain errors into HTTP errors: ``NotFound`` 404, ``Conflict`` 409, other
``LabError``\\ s 400 (a checkpoint path outside the roots, for one); as a
:class:`~server.lab.api.validation.ValidatedRoute` it parses JSON strictly and answers validation
errors with 422 without echoing the input.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine, Iterator
from pathlib import Path
from typing import Annotated, Any, Protocol

from fastapi import Depends, HTTPException, Request, Response, status
from sqlalchemy.orm import Session

from server.core.episode_format import EpisodeSource
from server.lab.api.validation import ValidatedRoute, unprocessable
from server.lab.context import LabContext
from server.lab.db import Conflict, LabError, NotFound
from server.station.station import RecorderUnavailable, StationInputError


class EpisodeSummaryLike(Protocol):
    episode_id: str
    path: Any
    n_ticks: int
    interrupted: bool
    reason: str


class StationControl(Protocol):
    """What the lab routers use of ``server.station.station.Station``."""

    def start_episode(
        self, *, episode_id: str, task: str, seed: int | None, source: EpisodeSource, metadata: dict[str, Any]
    ) -> None: ...

    def stop_episode(self, reason: str = "stopped") -> EpisodeSummaryLike: ...

    def discard_episode(self) -> None: ...

    def set_mode(self, name: str) -> None: ...

    def set_training_target(self, target: str) -> None: ...


def get_lab(request: Request) -> LabContext:
    lab: LabContext | None = getattr(request.app.state, "lab", None)
    if lab is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the lab services are not started")
    return lab


def get_session(request: Request) -> Iterator[Session]:
    """A database session; handlers commit explicitly, anything uncommitted is rolled back."""
    with get_lab(request).db.session() as session:
        yield session


def get_optional_station(request: Request) -> StationControl | None:
    """The station on ``app.state.station``, or None (override this one in tests)."""
    return getattr(request.app.state, "station", None)


def get_station(
    station: Annotated[StationControl | None, Depends(get_optional_station)],
) -> StationControl:
    if station is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "no station is running on this server")
    return station


def file_path_or_404(path: str | None, what: str) -> Path:
    if path is None or not Path(path).is_file():
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"{what} has no file on this server")
    return Path(path)


class LabRoute(ValidatedRoute):
    """A ValidatedRoute that also maps the lab's domain errors to 404 / 409 / 400."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def translated(request: Request) -> Response:
            try:
                return await handler(request)
            except NotFound as exc:
                raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from exc
            except Conflict as exc:
                raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
            except LabError as exc:
                raise HTTPException(status.HTTP_400_BAD_REQUEST, str(exc)) from exc

        return translated


def station_http_error(exc: Exception) -> HTTPException:
    """The HTTP answer to a station's refusal: 422 for a bad value (``StationInputError``), 503 while
    the recorder cannot take an episode (``RecorderUnavailable``: retry later), 409 otherwise (a
    call in the wrong state: busy, not started)."""
    if isinstance(exc, StationInputError):
        return unprocessable(("body",), str(exc))
    if isinstance(exc, RecorderUnavailable):
        return HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc), headers={"Retry-After": "5"})
    return HTTPException(status.HTTP_409_CONFLICT, str(exc))
