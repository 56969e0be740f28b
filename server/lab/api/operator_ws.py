"""The operator websocket ``/ws/operator?token=...``: binary msgpack frames of ``server.core.protocol``.

In: ``OperatorInput`` (latest wins, rate-limited), ``OperatorCommand`` (claim/release the lease,
start/stop an episode, ping). Out: ``StateSnapshot`` at ``OperatorConfig.snapshot_rate_hz`` and
typed ``ErrorMessage``\\ s. A missing or invalid token gets ``ErrorMessage(UNAUTHORIZED)`` and a
close with code 1008 (policy violation). Every bad frame is answered with a typed error and the
connection stays open; nothing here touches the robot (inputs go to the station's mailbox).

The operator session is checked continuously: before every frame and every
``SESSION_CHECK_INTERVAL_S`` whether or not frames arrive (the auth service's in-memory index),
its database row every ``SESSION_DB_RECHECK_S`` (revocations by another process), and a
revocation through this server's auth service ends control before the revoking request returns.
A revoked or expired session loses the lease and its input in the station at once (the deadman's
"no input"; the station also refuses input after ``expires_unix_s`` by itself), gets
``ErrorMessage(UNAUTHORIZED, fatal)`` and a close with ``SESSION_ENDED`` (4401) and a reason the
page shows. An exception no handler expected closes with 1011 and a typed ``INTERNAL`` error,
never a dropped socket.

Each connection's frames are paced: beyond ``FRAME_RATE_FACTOR`` times the input rate limit
(with as many times the burst) the handler waits before reading the next frame, so TCP flow
control slows a flooding client down instead of letting it hold the event loop that every other
page, the REST API and the honest operator share (``bench/attack.py`` measures it). The flooding
socket is kept, not closed: closing it makes the server parse the whole backlog in its buffers
at once to find the client's close reply, which starved the honest operator's input (measured
in docs/results/attack.md), while a paced socket costs at most its frame budget.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import secrets
import time
from collections.abc import Callable
from typing import Any, Final, Protocol

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from starlette.concurrency import run_in_threadpool

from server.core.episode_format import EpisodeSource
from server.core.episode_metadata import OPERATOR, OPERATOR_SESSION_ID, provenance
from server.core.protocol import (
    OPERATOR_MAX_FRAME_BYTES,
    Ack,
    ErrorCode,
    ErrorMessage,
    Message,
    OperatorAction,
    OperatorCommand,
    OperatorInput,
    OperatorLinkReport,
    ProtocolError,
    decode,
    encode,
    error_from_exception,
)
from server.lab.auth import OperatorIdentity, SessionListener, SessionState
from server.station.operator_session import ClientInfo, InputOutcome, TokenBucket
from server.station.station import Station, StationError

log = logging.getLogger(__name__)
router = APIRouter()

POLICY_VIOLATION: Final = 1008
INTERNAL_ERROR: Final = 1011
SESSION_ENDED: Final = 4401  # application close code: the operator session was revoked or expired
SESSION_CHECK_INTERVAL_S: Final = 0.25
SESSION_DB_RECHECK_S: Final = 2.0
FRAME_RATE_FACTOR: Final = 4  # frames of any kind, per connection, per allowed input
_ERROR_INTERVAL_S = 0.25  # at most one repeated error of a kind per client per interval


class OperatorAuth(Protocol):
    """What this endpoint needs of ``server.lab.auth.AuthService``."""

    def verify_staff(self, token: str) -> bool: ...

    def verify_operator(self, token: str) -> OperatorIdentity | None: ...

    def operator_session_state(self, session_id: str) -> SessionState: ...

    def refresh_operator_session(self, session_id: str) -> SessionState: ...

    def watch_operator_session(self, session_id: str, listener: SessionListener) -> Callable[[], None]: ...


def authenticate(
    auth: OperatorAuth, token: str, station_id: str
) -> tuple[ClientInfo | None, str, dict[str, Any]]:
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
    client = ClientInfo(client_id, label, "operator", expires_unix_s=identity.expires_at.timestamp())
    return client, "", {"operator_session": identity.session_id}


class _Connection:
    def __init__(
        self,
        websocket: WebSocket,
        station: Station,
        client: ClientInfo,
        extra: dict[str, Any],
        auth: OperatorAuth,
    ) -> None:
        self.ws = websocket
        self.station = station
        self.client = client
        self.extra = extra
        self.auth = auth
        self.session_id: str | None = extra.get("operator_session")  # None for staff
        self.metrics = getattr(websocket.app.state, "metrics", None)
        self._last_error_s: dict[ErrorCode, float] = {}
        self._send_lock = asyncio.Lock()
        self.end_reason = ""  # why the session ended ("revoked", "expired"); "" while it allows control
        self.ended = asyncio.Event()
        limits = station.config.operator
        self._frames = TokenBucket(
            FRAME_RATE_FACTOR * limits.max_input_rate_hz, FRAME_RATE_FACTOR * limits.input_burst
        )

    # ---------------------------------------------------------------- the session check

    def session_ended(self) -> bool:
        """Check the session now (in memory, ~1 us); on the first failed check control ends."""
        if self.end_reason:
            return True
        if self.session_id is None:
            return False
        state = self.auth.operator_session_state(self.session_id)
        if state is SessionState.ACTIVE:
            return False
        self.end_session(state)
        return True

    def end_session(self, state: SessionState) -> None:
        """Release control in the station (lease, input) and wake the handler to close the socket."""
        if self.end_reason:
            return
        self.end_reason = state.value
        self.station.sessions.end(self.client.client_id)
        self.ended.set()

    def on_revoked(self, loop: asyncio.AbstractEventLoop) -> SessionListener:
        """The auth service's listener, called on the revoking thread: control ends there and then."""

        def listener(session_id: str, state: SessionState) -> None:
            self.station.sessions.end(self.client.client_id)
            loop.call_soon_threadsafe(self.end_session, state)

        return listener

    async def watchdog(self) -> None:
        """Return once the session has ended, checking it every ``SESSION_CHECK_INTERVAL_S``."""
        if self.session_id is None:
            await self.ended.wait()
            return
        next_db_check_s = time.monotonic() + SESSION_DB_RECHECK_S
        while not self.session_ended():
            if time.monotonic() >= next_db_check_s:
                await run_in_threadpool(self.auth.refresh_operator_session, self.session_id)
                next_db_check_s = time.monotonic() + SESSION_DB_RECHECK_S
                continue
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.ended.wait(), SESSION_CHECK_INTERVAL_S)

    async def close_ended_session(self) -> None:
        why = f"operator session {self.end_reason}: ask lab staff for a new link"
        await self.send(ErrorMessage(ErrorCode.UNAUTHORIZED, why, fatal=True))
        await self.ws.close(code=SESSION_ENDED, reason=why)

    # ---------------------------------------------------------------- frames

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
            if self.session_ended():
                return
            await self.pace()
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
                case OperatorLinkReport():
                    self.station.sessions.report_link(self.client.client_id, message)
                case _:
                    await self.error(
                        ErrorCode.UNKNOWN_MESSAGE_TYPE,
                        f"operators send operator_input or operator_command, not {message.TYPE!r}",
                        throttle=True,
                    )

    async def pace(self) -> None:
        """Wait until this connection's frame budget allows one more frame."""
        while not self._frames.allow(time.monotonic()):  # a flood waits here, in TCP buffers
            await asyncio.sleep(1.0 / self._frames.rate_hz)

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
            case InputOutcome.LATE if self.metrics is not None:  # taken as no input (link_quality)
                self.metrics.rejected_frames.labels("late_by_client_clock").inc()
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
                        metadata=provenance(
                            participant=self.client.label,
                            more={OPERATOR: self.client.label, OPERATOR_SESSION_ID: self.session_id},
                        ),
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
    auth: OperatorAuth | None = getattr(websocket.app.state, "auth", None)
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
    connection = _Connection(websocket, station, client, extra, auth)
    station.sessions.connect(client)
    unwatch: Callable[[], None] | None = None
    if connection.session_id is not None:
        listener = connection.on_revoked(asyncio.get_running_loop())
        unwatch = auth.watch_operator_session(connection.session_id, listener)
    metrics = connection.metrics
    if metrics is not None:
        metrics.clients.inc()
    work = (connection.receiver(), connection.sender(), connection.watchdog())
    tasks = [asyncio.create_task(coroutine) for coroutine in work]
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for task in done:
            task.result()  # re-raise what ended it
        await _cancel(tasks)
        if connection.session_ended():
            await connection.close_ended_session()
    except (WebSocketDisconnect, ConnectionError):
        pass
    except RuntimeError as exc:  # sending on a closed socket
        log.info("operator %s: %s", client.label, exc)
    except Exception:  # a bug here must still close the socket with a code, not drop it
        log.exception("operator %s: unexpected error; closing with %d", client.label, INTERNAL_ERROR)
        await _cancel(tasks)
        with contextlib.suppress(Exception):
            await connection.send(ErrorMessage(ErrorCode.INTERNAL, "internal server error", fatal=True))
            await websocket.close(code=INTERNAL_ERROR)
    finally:
        if unwatch is not None:
            unwatch()
        station.sessions.disconnect(client.client_id)  # the lease ends; the input is dropped now
        if metrics is not None:
            metrics.clients.dec()
        await _cancel(tasks)


async def _cancel(tasks: list[asyncio.Task[None]]) -> None:
    """Cancel the connection's tasks and wait for them (what ended one was handled already)."""
    for task in tasks:
        task.cancel()
    for task in tasks:
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task
