"""The policy server (``blendagger worker``): websocket + msgpack with ``server.core.protocol``.

Every connection first receives ``ServerMetadata``; then it may send ``infer``, ``confidence``,
``reset`` and ``load`` (hot reload: the new checkpoint is loaded off the loop and swapped in;
requests already running finish on the old model). Inference runs in a thread executor, never on
the event loop, so several clients are served. Malformed, unknown or wrong-shape frames are
answered with a typed ``ErrorMessage`` and the connection stays open.

Who may connect (``server.core.worker_auth``): the worker requires an API key unless started with
``allow_unauthenticated`` (then it binds to loopback only); the opening handshake carries it as
``Authorization: Bearer <key>``, ``Authorization: Api-Key <key>`` or ``X-API-Key`` (HTTP 401
otherwise). A handshake with an ``Origin`` header (a web page) gets 403 unless the origin is in
``allowed_origins``. ``load`` reads only checkpoints under ``checkpoint_roots`` (``forbidden``
otherwise). One greedy client cannot starve the others: at most ``max_connections`` connections
(more get HTTP 503) and ``max_in_flight_per_connection`` requests each (the worker reads no further
frame from a connection until one is answered); the inference queue is FIFO, so every connection
waits behind at most one request of each other. ``GET /healthz`` answers 200 with the loaded
checkpoint id and the process id, without a key.

openpi's protocol on the same port (``policy_worker.openpi_compat``): a frame that is a map
without ``"type"`` is an openpi observation (keys mapped as that module documents; one
observation (*shape) or a history (T, *shape)), answered with ``{"actions", "confidence",
"server_timing"}``, so openpi's ``WebsocketClientPolicy`` works unchanged (its ``Api-Key`` header
included). From its first such frame a connection follows openpi's error convention: a failed
request is answered with a text frame saying why and the connection is closed with 1011, so the
client raises instead of taking the error for actions. Connections that never sent one keep
the project's typed ``ErrorMessage`` replies.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import threading
import time
import traceback
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from http import HTTPStatus
from pathlib import Path
from typing import Any

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.frames import CloseCode
from websockets.http11 import Request, Response

from policy_worker.checkpoint import resolve_checkpoint_path
from policy_worker.errors import CheckpointError, CheckpointPathError, ObservationError
from policy_worker.local_policy import LocalDiffusionPolicy
from policy_worker.openpi_compat import ERROR_CLOSE_CODE, ERROR_CLOSE_REASON, policy_observation
from policy_worker.worker_config import WorkerConfig, resolve_api_key, write_served_checkpoint
from server.core import protocol as p
from server.core.worker_auth import key_from_headers, key_matches

log = logging.getLogger(__name__)


class PolicyWorker:
    """Serves one ``LocalDiffusionPolicy`` (swappable by ``load``) to many websocket clients."""

    def __init__(
        self,
        config: WorkerConfig,
        policy: LocalDiffusionPolicy | None = None,
        environ: Mapping[str, str] | None = None,
    ) -> None:
        self.config = config
        self._api_key = resolve_api_key(config, os.environ if environ is None else environ)
        self._roots = tuple(Path(root).resolve() for root in config.load_roots)
        self.policy = policy or LocalDiffusionPolicy.from_checkpoint(config.checkpoint, config.device)
        self._infer_pool = ThreadPoolExecutor(config.infer_threads, thread_name_prefix="policy-infer")
        self._load_pool = ThreadPoolExecutor(1, thread_name_prefix="policy-load")
        self._server: Server | None = None
        self._connections: set[ServerConnection] = set()
        self._openpi_connections: set[ServerConnection] = set()  # they follow openpi's error convention
        self.port = config.port

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        self._server = await serve(
            self._handle,
            self.config.host,
            self.config.port,
            process_request=self._process_request,
            max_size=2 * self.config.max_frame_bytes,
            max_queue=2,  # frames buffered per connection before TCP pushes back
            compression=None,
        )
        self.port = next(iter(self._server.sockets)).getsockname()[1]
        self._record_served(Path(self.config.checkpoint))
        log.info(
            "policy worker on ws://%s:%d (%s)", self.config.host, self.port, self.policy.spec.checkpoint_id
        )

    async def stop(self) -> None:
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
        self._infer_pool.shutdown(wait=False, cancel_futures=True)
        self._load_pool.shutdown(wait=False, cancel_futures=True)

    async def serve_forever(self) -> None:
        await self.start()
        assert self._server is not None
        await self._server.serve_forever()

    # ------------------------------------------------------------------ HTTP side

    def _process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        origins = request.headers.get_all("Origin")
        refused = [origin for origin in origins if origin not in self.config.allowed_origins]
        if refused:
            return connection.respond(
                HTTPStatus.FORBIDDEN,
                f"browser origin {refused[0][:200]!r} may not use the policy worker (allowed_origins)\n",
            )
        if request.path.split("?")[0] == "/healthz":
            body = json.dumps(
                {"status": "ok", "checkpoint_id": self.policy.spec.checkpoint_id, "pid": os.getpid()}
            )
            return connection.respond(HTTPStatus.OK, body + "\n")
        if self._api_key is not None:
            given = key_from_headers(
                request.headers.get_all("Authorization"), request.headers.get_all("X-API-Key")
            )
            if not key_matches(given, self._api_key):
                return connection.respond(
                    HTTPStatus.UNAUTHORIZED,
                    "missing or wrong API key (Authorization: Bearer <key> or Api-Key <key>)\n",
                )
        if len(self._connections) >= self.config.max_connections:
            return connection.respond(
                HTTPStatus.SERVICE_UNAVAILABLE,
                f"the worker serves at most {self.config.max_connections} connections; try again later\n",
            )
        return None

    # ------------------------------------------------------------------ websocket side

    def metadata(self) -> p.ServerMetadata:
        spec = self.policy.spec
        return p.ServerMetadata(
            policy_name=spec.name,
            checkpoint_id=spec.checkpoint_id,
            action_dim=spec.action_dim,
            horizon=spec.horizon,
            n_action_steps=spec.n_action_steps,
            obs_history=spec.obs_history,
            observation_shapes=dict(spec.observation_shapes),
            warning=self.policy.warning()[:500],
        )

    async def _handle(self, connection: ServerConnection) -> None:
        if len(self._connections) >= self.config.max_connections:  # raced past _process_request
            await connection.close(CloseCode.TRY_AGAIN_LATER, "too many connections")
            return
        self._connections.add(connection)
        slots = asyncio.Semaphore(self.config.max_in_flight_per_connection)
        running: set[asyncio.Task[None]] = set()
        closed = asyncio.ensure_future(connection.wait_closed())
        try:
            await connection.send(p.encode(self.metadata()))
            while True:
                # No further frame is read while the connection is at its limit (backpressure).
                slot = asyncio.ensure_future(slots.acquire())
                await asyncio.wait((slot, closed), return_when=asyncio.FIRST_COMPLETED)
                if not slot.done():
                    slot.cancel()
                    break
                try:
                    frame = await connection.recv()
                except ConnectionClosed:
                    break
                task = asyncio.create_task(self._answer_and_send(connection, frame, slots))
                running.add(task)
                task.add_done_callback(running.discard)
        except ConnectionClosed:
            pass  # the client went away, possibly mid-request: nothing to answer
        finally:
            closed.cancel()
            for task in running:  # queued inference of a gone client is dropped (a load completes)
                task.cancel()
            self._connections.discard(connection)
            self._openpi_connections.discard(connection)

    async def _answer_and_send(
        self, connection: ServerConnection, frame: str | bytes, slots: asyncio.Semaphore
    ) -> None:
        try:
            reply = await self._answer(frame, connection)
            await connection.send(reply)
            if isinstance(reply, str):  # openpi's convention: the error as text, then close
                await connection.close(ERROR_CLOSE_CODE, ERROR_CLOSE_REASON)
        except ConnectionClosed:
            pass
        finally:
            slots.release()

    async def _answer(self, frame: str | bytes, connection: ServerConnection | None = None) -> bytes | str:
        """The reply frame: binary, or text for a failed request of an openpi connection."""
        request_id = -1
        try:
            if isinstance(frame, str):
                raise p.MalformedFrame("text frames are not accepted; send binary msgpack")
            payload = p.unpackb(frame, self.config.max_frame_bytes)
            if isinstance(payload, dict) and "type" not in payload:
                if connection is not None:
                    self._openpi_connections.add(connection)
                return await self._answer_openpi(payload)
            message = _decode_payload(payload)
            request_id = int(getattr(message, "request_id", -1))
            return p.encode(await self._dispatch(message))
        except Exception as exc:  # the worker must survive anything one request does
            if connection is not None and connection in self._openpi_connections:
                return _openpi_error_text(exc)
            return p.encode(_error_reply(exc, request_id))

    async def _dispatch(self, message: p.Message) -> p.Message:
        loop = asyncio.get_running_loop()
        policy = self.policy  # requests keep the model they started with across a reload
        match message:
            case p.InferRequest(request_id=rid, observation=obs):
                t0 = time.perf_counter()
                chunk = await loop.run_in_executor(self._infer_pool, policy.infer_stacked, obs)
                timings = {**chunk.timings_ms, "server_ms": (time.perf_counter() - t0) * 1000.0}
                return p.InferReply(
                    rid,
                    chunk.actions,
                    chunk.confidence,
                    1.0 - chunk.confidence,
                    timings,
                    chunk.checkpoint_id,
                    knn_distance=chunk.knn_distance,
                    knn_bounds=chunk.knn_bounds,
                )
            case p.ConfidenceRequest(request_id=rid, observation=obs):
                t0 = time.perf_counter()
                u_hat = await loop.run_in_executor(self._infer_pool, policy.uncertainty, obs)
                return p.ConfidenceReply(
                    rid, 1.0 - u_hat, u_hat, {"server_ms": (time.perf_counter() - t0) * 1000.0}
                )
            case p.ResetRequest(request_id=rid):
                policy.reset()
                return p.Ack(rid, policy.spec.checkpoint_id)
            case p.LoadRequest(request_id=rid, checkpoint_path=path):
                resolved = resolve_checkpoint_path(path, self._roots)
                # Shielded: a load that started is swapped in even if its client goes away.
                return p.Ack(rid, await asyncio.shield(self._load(resolved)))
            case _:
                raise p.UnknownMessageType(f"the worker does not answer {message.TYPE!r}")

    async def _load(self, path: Path) -> str:
        new = await asyncio.get_running_loop().run_in_executor(
            self._load_pool, LocalDiffusionPolicy.from_checkpoint, path, self.config.device
        )
        self.policy = new
        self._record_served(path)
        log.info("loaded checkpoint %s from %s", new.spec.checkpoint_id, path)
        return new.spec.checkpoint_id

    def _record_served(self, checkpoint: Path) -> None:
        if self.config.served_checkpoint_file is None:
            return
        try:
            write_served_checkpoint(self.config.served_checkpoint_file, checkpoint)
        except OSError as exc:  # the model is served either way; a restart would use the older one
            log.warning(
                "cannot record the served checkpoint in %s: %s", self.config.served_checkpoint_file, exc
            )

    async def _answer_openpi(self, payload: dict[Any, Any]) -> bytes:
        policy = self.policy
        observation = policy_observation(payload, policy.spec.observation_shapes)
        t0 = time.perf_counter()
        chunk = await asyncio.get_running_loop().run_in_executor(
            self._infer_pool, policy.infer_stacked, observation
        )
        timing = {"infer_ms": (time.perf_counter() - t0) * 1000.0, **chunk.timings_ms}
        return p.packb({"actions": chunk.actions, "confidence": chunk.confidence, "server_timing": timing})


def _openpi_error_text(exc: Exception) -> str:
    """The text frame that answers a failed openpi request (openpi's server sends its traceback)."""
    reply = _error_reply(exc, -1)
    if reply.code is p.ErrorCode.INTERNAL:  # unexpected: the traceback, as openpi's server sends
        return "".join(traceback.format_exception(exc))
    return f"blendagger worker: {reply.code.value}: {reply.message}"


def _error_reply(exc: Exception, request_id: int) -> p.ErrorMessage:
    """The typed error that answers a failed request."""
    match exc:
        case p.ProtocolError():
            return p.error_from_exception(exc, request_id)
        case ObservationError():
            return p.ErrorMessage(p.ErrorCode.INVALID_FIELD, str(exc), request_id)
        case CheckpointPathError():
            return p.ErrorMessage(p.ErrorCode.FORBIDDEN, str(exc), request_id)
        case CheckpointError():
            return p.ErrorMessage(p.ErrorCode.BAD_REQUEST, str(exc), request_id)
    log.error("request %d failed", request_id, exc_info=exc)
    return p.ErrorMessage(p.ErrorCode.INTERNAL, f"{type(exc).__name__}: {exc}", request_id)


def _decode_payload(payload: object) -> p.Message:
    """``server.core.protocol.decode`` on an already unpacked frame."""
    if not isinstance(payload, dict):
        raise p.MalformedFrame(f"a frame must be a map, got {type(payload).__name__}")
    if payload.get("v") != p.PROTOCOL_VERSION:
        raise p.VersionMismatch(
            f"protocol version {payload.get('v')!r}; this side speaks {p.PROTOCOL_VERSION}"
        )
    kind = payload.get("type")
    cls = p.MESSAGE_FROM_TYPE.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise p.UnknownMessageType(
            f"unknown message type {kind!r}; valid: {', '.join(sorted(p.MESSAGE_FROM_TYPE))}"
        )
    return p.from_fields(cls, payload)


class WorkerThread:
    """A ``PolicyWorker`` on its own event-loop thread (tests, or embedding in another process)."""

    def __init__(self, worker: PolicyWorker) -> None:
        self.worker = worker
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="policy-worker", daemon=True)

    def __enter__(self) -> WorkerThread:
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self.worker.start(), self._loop).result(timeout=30)
        return self

    def __exit__(self, *exc: object) -> None:
        asyncio.run_coroutine_threadsafe(self.worker.stop(), self._loop).result(timeout=30)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=10)

    @property
    def url(self) -> str:
        return f"ws://{self.worker.config.host}:{self.worker.port}"
