"""The operator page's camera views: ``/ws/cameras?token=...[&fps=N]``.

Transport: one websocket per page, chosen over MJPEG (``multipart/x-mixed-replace``) and
polling because it carries the operator token like ``/ws/operator`` (a plain ``<img src>``
cannot send it but in the URL of every request), the frame's index and capture age with each
image, the cameras' health on the same connection, and an acknowledgement per frame: the server
sends a camera's newest encoded frame only while fewer than ``max_in_flight`` of that camera's
frames are unacknowledged, so a slow page or link never has frames queued for it (latest wins;
older frames are skipped, not delayed). Frames of a camera go out at most ``fps`` per second
(the page's ``fps`` parameter, capped by ``CameraStreamConfig.max_fps``).

Messages (``server.lab.camera_stream``): server -> page, text ``{"type": "hello", "cameras":
[names], "stale_limit_s", "max_fps", "max_in_flight"}`` once, text ``{"type": "status",
"cameras": [{name, kind, state, reason, age_s}]}`` every ``status_period_s``, binary frames
(``FRAME_HEADER`` + JPEG); page -> server, text ``{"ack": seq}`` once a frame is shown. A
missing or invalid token is refused like the operator websocket (an ``error`` message, close
1008); an operator session revoked or expired while watching is closed with 4401. JPEG encoding
happens on the encoder's thread (``CameraJpegEncoder``), never here and never on the loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections import deque
from typing import Any, Final

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from starlette.concurrency import run_in_threadpool

from server.lab.api.operator_ws import (
    POLICY_VIOLATION,
    SESSION_DB_RECHECK_S,
    SESSION_ENDED,
    OperatorAuth,
    authenticate,
)
from server.lab.auth import SessionState
from server.lab.camera_stream import CameraJpegEncoder, pack_frame
from server.station.operator_session import TokenBucket
from server.station.station import Station

log = logging.getLogger(__name__)
router = APIRouter()

NO_CAMERAS: Final = 1000  # a normal close: this station has no cameras (after the hello)
MAX_ACK_RATE_FACTOR: Final = 4  # page messages beyond 4x the frames it may receive are a flood
MAX_PAGE_MESSAGE_BYTES: Final = 256


async def _refuse(websocket: WebSocket, code: str, message: str, close_code: int) -> None:
    with contextlib.suppress(Exception):
        await websocket.send_text(json.dumps({"type": "error", "code": code, "message": message}))
        await websocket.close(code=close_code, reason=message[:120])


class _CameraPage:
    """One page's stream: what was sent, what is acknowledged, when the next status is due."""

    def __init__(
        self,
        websocket: WebSocket,
        encoder: CameraJpegEncoder,
        auth: OperatorAuth,
        session_id: str | None,
        fps: float,
    ) -> None:
        self.ws = websocket
        self.encoder = encoder
        self.auth = auth
        self.session_id = session_id
        self.period_s = 1.0 / fps
        config = encoder.config
        self.max_in_flight = config.max_in_flight
        self.names = encoder.names
        self.sent_index: dict[str, int] = {}
        self.sent_at_s: dict[str, float] = dict.fromkeys(self.names, -math.inf)
        self.in_flight: dict[str, deque[tuple[int, float]]] = {n: deque() for n in self.names}
        self.slot_of_seq: dict[int, str] = {}
        self.seq = 0
        self.end_reason = ""
        self.frames_sent = 0
        self._messages = TokenBucket(MAX_ACK_RATE_FACTOR * fps * max(1, len(self.names)) + 4, 64)
        self.watcher = encoder.watch(asyncio.get_running_loop())

    def session_ended(self) -> bool:
        if self.end_reason:
            return True
        if self.session_id is None:
            return False
        state = self.auth.operator_session_state(self.session_id)
        if state is SessionState.ACTIVE:
            return False
        self.end_reason = state.value
        return True

    async def sender(self) -> None:
        config = self.encoder.config
        next_status_s = 0.0
        next_db_check_s = time.monotonic() + SESSION_DB_RECHECK_S
        while not self.session_ended():
            now_s = time.monotonic()
            if self.session_id is not None and now_s >= next_db_check_s:
                await run_in_threadpool(self.auth.refresh_operator_session, self.session_id)
                next_db_check_s = now_s + SESSION_DB_RECHECK_S
                continue
            if now_s >= next_status_s:
                statuses = self.encoder.statuses()  # a lock and a few fields per camera
                await self.ws.send_text(json.dumps({"type": "status", "cameras": statuses}))
                next_status_s = now_s + config.status_period_s
            wake_s = await self.send_new_frames(now_s)
            timeout_s = max(0.0, min(next_status_s, wake_s) - time.monotonic())
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.watcher.new_frame.wait(), timeout_s)
            self.watcher.new_frame.clear()

    async def send_new_frames(self, now_s: float) -> float:
        """Send each camera's newest unsent frame that its rate and credit allow; the next wake time."""
        ack_timeout_s = self.encoder.config.ack_timeout_s
        wake_s = now_s + 1.0
        for slot, name in enumerate(self.names):
            in_flight = self.in_flight[name]
            while in_flight and now_s - in_flight[0][1] > ack_timeout_s:
                self.slot_of_seq.pop(in_flight.popleft()[0], None)
            frame = self.encoder.latest(name)
            if frame is None or self.sent_index.get(name) == frame.index:
                continue
            if len(in_flight) >= self.max_in_flight:
                wake_s = min(wake_s, in_flight[0][1] + ack_timeout_s)  # or an ack wakes us
                continue
            due_s = self.sent_at_s[name] + self.period_s
            if now_s < due_s:
                wake_s = min(wake_s, due_s)
                continue
            seq = self.seq
            self.seq += 1
            await self.ws.send_bytes(pack_frame(slot, seq, frame, time.monotonic()))
            self.sent_index[name] = frame.index
            self.sent_at_s[name] = now_s
            in_flight.append((seq, now_s))
            self.slot_of_seq[seq] = name
            self.frames_sent += 1
        return wake_s

    async def receiver(self) -> None:
        while True:
            message = await self.ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            if not self._messages.allow(time.monotonic()):
                self.end_reason = "flood"
                return
            self.on_ack(message.get("text"))

    def on_ack(self, text: str | None) -> None:
        """``{"ack": seq}``: that frame was shown; anything else is ignored (and counted)."""
        if text is None or len(text) > MAX_PAGE_MESSAGE_BYTES:
            return
        try:
            seq = json.loads(text).get("ack")
        except (ValueError, AttributeError):
            return
        if not isinstance(seq, int) or isinstance(seq, bool):
            return
        name = self.slot_of_seq.pop(seq, None)
        if name is None:
            return
        in_flight = self.in_flight[name]
        for item in list(in_flight):
            if item[0] == seq:
                in_flight.remove(item)
                break
        self.watcher.new_frame.set()  # credit is back: send the newest frame now

    async def close_if_refused(self) -> None:
        if self.end_reason == "flood":
            why = "camera page messages beyond the ack rate"
            await _refuse(self.ws, "rate_limited", why, POLICY_VIOLATION)
        elif self.end_reason:
            why = f"operator session {self.end_reason}: ask lab staff for a new link"
            await _refuse(self.ws, "unauthorized", why, SESSION_ENDED)


def _page_fps(raw: str, max_fps: float) -> float:
    try:
        fps = float(raw) if raw else max_fps
    except ValueError:
        return max_fps
    return min(max_fps, fps) if math.isfinite(fps) and fps >= 1.0 else max_fps


@router.websocket("/ws/cameras")
async def camera_socket(websocket: WebSocket, token: str = "", fps: str = "") -> None:
    station: Station | None = getattr(websocket.app.state, "station", None)
    auth: OperatorAuth | None = getattr(websocket.app.state, "auth", None)
    encoder: CameraJpegEncoder | None = getattr(websocket.app.state, "camera_stream", None)
    await websocket.accept()
    if station is None or auth is None:
        await _refuse(websocket, "not_ready", "the station is not running", 1013)
        return
    client, why, extra = await run_in_threadpool(authenticate, auth, token, station.config.station_id)
    if client is None:
        await _refuse(websocket, "unauthorized", why, POLICY_VIOLATION)
        return
    hello: dict[str, Any] = {"type": "hello", "cameras": [], "stale_limit_s": None}
    if encoder is None:
        await websocket.send_text(json.dumps(hello))
        await websocket.close(code=NO_CAMERAS, reason="this station has no cameras")
        return
    config = encoder.config
    page_fps = _page_fps(fps, config.max_fps)
    hello |= {
        "cameras": list(encoder.names),
        "stale_limit_s": encoder.feed.stale_limit_s,
        "max_fps": page_fps,
        "max_in_flight": config.max_in_flight,
    }
    await websocket.send_text(json.dumps(hello))
    page = _CameraPage(websocket, encoder, auth, extra.get("operator_session"), page_fps)
    tasks = [asyncio.create_task(page.sender()), asyncio.create_task(page.receiver())]
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for task in done:
            task.result()
        await page.close_if_refused()
    except (WebSocketDisconnect, ConnectionError):
        pass
    except RuntimeError as exc:  # sending on a closed socket
        log.info("camera page %s: %s", client.label, exc)
    finally:
        encoder.unwatch(page.watcher)
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
