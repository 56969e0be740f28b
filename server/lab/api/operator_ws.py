"""The operator websocket ``/ws/operator?token=...``: binary msgpack frames of ``server.core.protocol``.

In: ``OperatorInput`` (latest wins, rate-limited), ``OperatorCommand`` (claim/release the lease,
start/stop an episode, ping). Out: ``StateSnapshot`` at ``OperatorConfig.snapshot_rate_hz`` and
typed ``ErrorMessage``\\ s. A missing or invalid token gets ``ErrorMessage(UNAUTHORIZED)`` and a
close with code 1008 (policy violation). Every bad frame is answered with a typed error and the
connection stays open; nothing here touches the robot (inputs go to the station's mailbox).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import secrets
import time
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from starlette.concurrency import run_in_threadpool

from server.core.episode_format import EpisodeSource
from server.core.protocol import (
    OPERATOR_MAX_FRAME_BYTES,
    Ack,
    ErrorCode,
    ErrorMessage,
    Message,
    OperatorAction,
    OperatorCommand,
    OperatorInput,
    ProtocolError,
    decode,
    encode,
    error_from_exception,
)
from server.station.operator_session import ClientInfo, InputOutcome
from server.station.station import Station, StationError

log = logging.getLogger(__name__)
router = APIRouter()

POLICY_VIOLATION = 1008
_ERROR_INTERVAL_S = 0.25  # at most one repeated error of a kind per client per interval


def authenticate(auth: Any, token: str, station_id: str) -> tuple[ClientInfo | None, str, dict[str, Any]]:
    """The client behind ``token``: staff, or an operator of this station. (None, why, {}) if refused."""
    if not token:
        return None, "no token: connect to /ws/operator?token=<operator or staff token>", {}
    client_id = secrets.token_hex(8)
    if auth.verify_staff(token):
        return ClientInfo(client_id, "staff", "staff"), "", {}
    identity = auth.verify_operator(token)
    if identity is None:
        return None, "invalid, expired or revoked token", {}
    if identity.station != station_id:
        return None, f"this token is for station {identity.station!r}, not {station_id!r}", {}
    label = identity.label or f"operator-{identity.session_id[:6]}"
    return ClientInfo(client_id, label, "operator"), "", {"operator_session": identity.session_id}


class _Connection:
    def __init__(
        self, websocket: WebSocket, station: Station, client: ClientInfo, extra: dict[str, Any]
    ) -> None:
        self.ws = websocket
        self.station = station
        self.client = client
        self.extra = extra
        self.metrics = getattr(websocket.app.state, "metrics", None)
        self._last_error_s: dict[ErrorCode, float] = {}
        self._send_lock = asyncio.Lock()

    async def send(self, message: Message) -> None:
        async with self._send_lock:
            await self.ws.send_bytes(encode(message))

    async def error(self, code: ErrorCode, text: str, throttle: bool = False) -> None:
        if self.metrics is not None:
            self.metrics.rejected_frames.labels(code.value).inc()
        now_s = time.monotonic()
        if throttle and now_s - self._last_error_s.get(code, -1e9) < _ERROR_INTERVAL_S:
            return
        self._last_error_s[code] = now_s
        await self.send(ErrorMessage(code=code, message=text))

    async def sender(self) -> None:
        period_s = 1.0 / self.station.config.operator.snapshot_rate_hz
        seq = -1
        next_s = time.monotonic()
        while True:
            next_s += period_s
            await asyncio.sleep(max(0.0, next_s - time.monotonic()))
            if time.monotonic() - next_s > period_s:
                next_s = time.monotonic()  # fell behind: do not burst
            if self.station.snapshot_seq == seq:
                continue
            seq = self.station.snapshot_seq
            snapshot = self.station.snapshot()
            mine = self.station.sessions.controller_id() == self.client.client_id
            await self.send(dataclasses.replace(snapshot, you_control=mine))

    async def receiver(self) -> None:
        while True:
            frame = await self.ws.receive()
            if frame["type"] == "websocket.disconnect":
                return
            data = frame.get("bytes")
            if data is None:
                await self.error(
                    ErrorCode.MALFORMED_FRAME, "send binary msgpack frames, not text", throttle=True
                )
                continue
            try:
                message = decode(data, max_bytes=OPERATOR_MAX_FRAME_BYTES)
            except ProtocolError as exc:
                error = error_from_exception(exc)
                await self.error(error.code, error.message, throttle=True)
                continue
            match message:
                case OperatorInput():
                    await self.on_input(message)
                case OperatorCommand():
                    await self.on_command(message)
                case _:
                    await self.error(
                        ErrorCode.UNKNOWN_MESSAGE_TYPE,
                        f"operators send operator_input or operator_command, not {message.TYPE!r}",
                        throttle=True,
                    )

    async def on_input(self, value: OperatorInput) -> None:
        outcome = self.station.submit_operator_input(self.client.client_id, value)
        match outcome:
            case InputOutcome.RATE_LIMITED:
                rate = self.station.config.operator.max_input_rate_hz
                await self.error(ErrorCode.RATE_LIMITED, f"input above {rate:.0f} Hz dropped", throttle=True)
            case InputOutcome.NOT_CONTROLLER:
                await self.error(
                    ErrorCode.FORBIDDEN, "claim the control lease before sending input", throttle=True
                )
            case _:
                pass

    async def on_command(self, command: OperatorCommand) -> None:
        sessions = self.station.sessions
        me = self.client.client_id
        match command.action:
            case OperatorAction.PING:
                await self.send(Ack(request_id=0, detail=f"pong {command.client_time_ms}"))
            case OperatorAction.CLAIM:
                if sessions.claim(me):
                    await self.send(Ack(request_id=0, detail="lease claimed"))
                else:
                    holder = sessions.controller_label()
                    await self.error(
                        ErrorCode.FORBIDDEN, f"{holder} holds the control lease; wait for release"
                    )
            case OperatorAction.RELEASE:
                sessions.release(me)
                await self.send(Ack(request_id=0, detail="lease released"))
            case OperatorAction.START_EPISODE | OperatorAction.STOP_EPISODE:
                await self.on_episode(command.action)

    async def on_episode(self, action: OperatorAction) -> None:
        config = self.station.config.operator
        if not config.operators_may_run_episodes and self.client.role != "staff":
            await self.error(ErrorCode.FORBIDDEN, "episodes on this station are started by lab staff")
            return
        if self.station.sessions.controller_id() != self.client.client_id:
            await self.error(ErrorCode.FORBIDDEN, "claim the control lease before starting or stopping")
            return
        try:
            if action is OperatorAction.START_EPISODE:
                episode_id = time.strftime("op-%Y%m%d-%H%M%S-") + secrets.token_hex(3)
                await run_in_threadpool(
                    lambda: self.station.start_episode(
                        episode_id=episode_id,
                        task=config.default_task,
                        seed=None,
                        source=EpisodeSource.COLLECTION,
                        metadata={"operator": self.client.label, **self.extra},
                    )
                )
                await self.send(Ack(request_id=0, detail=f"episode {episode_id} started"))
            else:
                summary = await run_in_threadpool(self.station.stop_episode)
                await self.send(Ack(request_id=0, detail=f"episode {summary.episode_id} stopped"))
        except StationError as exc:
            await self.error(ErrorCode.BAD_REQUEST, str(exc))


@router.websocket("/ws/operator")
async def operator_socket(websocket: WebSocket, token: str = "") -> None:
    station: Station | None = getattr(websocket.app.state, "station", None)
    auth = getattr(websocket.app.state, "auth", None)
    await websocket.accept()
    if station is None or auth is None:
        await websocket.send_bytes(
            encode(ErrorMessage(ErrorCode.NOT_READY, "the station is not running", fatal=True))
        )
        await websocket.close(code=1013)
        return
    client, why, extra = authenticate(auth, token, station.config.station_id)
    if client is None:
        await websocket.send_bytes(encode(ErrorMessage(ErrorCode.UNAUTHORIZED, why, fatal=True)))
        await websocket.close(code=POLICY_VIOLATION)
        return
    connection = _Connection(websocket, station, client, extra)
    station.sessions.connect(client)
    metrics = connection.metrics
    if metrics is not None:
        metrics.clients.inc()
    sender = asyncio.create_task(connection.sender())
    try:
        await connection.receiver()
    except WebSocketDisconnect:
        pass
    except RuntimeError as exc:  # sending on a closed socket
        log.info("operator %s: %s", client.label, exc)
    finally:
        station.sessions.disconnect(client.client_id)  # the lease ends; the input is dropped now
        sender.cancel()
        if metrics is not None:
            metrics.clients.dec()
        with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError):
            await sender
