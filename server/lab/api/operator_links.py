"""``GET /api/operator-links``: each connected operator page's link quality, for the staff console.

Round trip, how old its newest input was on arrival (by the page's clock), its frame delay and
timer lag, how far it has degraded its 3D view, and how many of its inputs arrived too late to
count (``server.station.link_quality``). Staff only.
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request, status

from server.lab.auth import require_staff
from server.station.station import Station

router = APIRouter(prefix="/api/operator-links", tags=["station"], dependencies=[Depends(require_staff)])


def _station(request: Request) -> Station:
    station: Station | None = getattr(request.app.state, "station", None)
    if station is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "no station is running on this server")
    return station


@router.get("", summary="Link quality of every connected operator page (controller first)")
def operator_links(station: Annotated[Station, Depends(_station)]) -> dict[str, Any]:
    deadman_ms = station.config.operator.deadman_s * 1000.0
    rows = [dataclasses.asdict(q) for q in station.sessions.link_qualities()]
    return {"deadman_ms": deadman_ms, "links": rows}
