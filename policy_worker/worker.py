"""The policy server (``blendagger worker``): websocket + msgpack with ``server.core.protocol``.

Every connection first receives ``ServerMetadata``; then it may send ``infer``, ``confidence``,
``reset`` and ``load`` (hot reload: the new checkpoint is loaded off the loop and swapped in;
requests already running finish on the old model). Inference runs in a thread executor, never on
the event loop, so several clients are served. Malformed, unknown or wrong-shape frames are
answered with a typed ``ErrorMessage`` and the connection stays open. When an API key is set, the
opening handshake must carry ``X-API-Key: <key>`` or ``Authorization: Bearer <key>`` (HTTP 401
otherwise). ``GET /healthz`` answers 200 with the loaded checkpoint id, without a key.

Bonus, openpi compatibility: a frame that is a bare observation map (no ``"type"``), arrays
(T_o, *shape) or (*shape), is answered openpi-style with ``{"actions", "server_timing"}``.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from http import HTTPStatus
from pathlib import Path
from typing import Any

import numpy as np
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from policy_worker.errors import CheckpointError, ConfigError, ObservationError
from policy_worker.local_policy import LocalDiffusionPolicy
from server.core import protocol as p

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorkerConfig:
    checkpoint: Path
    host: str = "127.0.0.1"
    port: int = 8765  # 0: any free port (see PolicyWorker.port)
    api_key: str | None = None
    device: str = "cpu"
    infer_threads: int = 2
    max_frame_bytes: int = p.DEFAULT_MAX_FRAME_BYTES

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ConfigError("port must be in [0, 65535]")
        if self.infer_threads < 1:
            raise ConfigError("infer_threads must be >= 1")
        if self.api_key is not None and not self.api_key:
            raise ConfigError("api_key must be non-empty when set")


class PolicyWorker:
    """Serves one ``LocalDiffusionPolicy`` (swappable by ``load``) to many websocket clients."""

    def __init__(self, config: WorkerConfig, policy: LocalDiffusionPolicy | None = None) -> None:
        self.config = config
        self.policy = policy or LocalDiffusionPolicy.from_checkpoint(config.checkpoint, config.device)
        self._infer_pool = ThreadPoolExecutor(config.infer_threads, thread_name_prefix="policy-infer")
        self._load_pool = ThreadPoolExecutor(1, thread_name_prefix="policy-load")
        self._server: Server | None = None
        self.port = config.port

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        self._server = await serve(
            self._handle,
            self.config.host,
            self.config.port,
            process_request=self._process_request,
            max_size=2 * self.config.max_frame_bytes,
            compression=None,
        )
        self.port = next(iter(self._server.sockets)).getsockname()[1]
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
        if request.path.split("?")[0] == "/healthz":
            body = json.dumps({"status": "ok", "checkpoint_id": self.policy.spec.checkpoint_id})
            return connection.respond(HTTPStatus.OK, body + "\n")
        if self.config.api_key is None:
            return None
        given = request.headers.get("X-API-Key") or ""
        auth = request.headers.get("Authorization") or ""
        if auth.startswith("Bearer "):
            given = given or auth[len("Bearer ") :]
        if hmac.compare_digest(given.encode(), self.config.api_key.encode()):
            return None
        return connection.respond(HTTPStatus.UNAUTHORIZED, "missing or wrong API key (X-API-Key header)\n")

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
        )

    async def _handle(self, connection: ServerConnection) -> None:
        try:
            await connection.send(p.encode(self.metadata()))
            async for frame in connection:
                reply = await self._answer(frame)
                await connection.send(reply)
        except ConnectionClosed:
            pass  # the client went away, possibly mid-request: nothing to answer

    async def _answer(self, frame: str | bytes) -> bytes:
        request_id = -1
        try:
            if isinstance(frame, str):
                raise p.MalformedFrame("text frames are not accepted; send binary msgpack")
            payload = p.unpackb(frame, self.config.max_frame_bytes)
            if isinstance(payload, dict) and "type" not in payload:
                return await self._answer_openpi(payload)
            message = _decode_payload(payload)
            request_id = int(getattr(message, "request_id", -1))
            return p.encode(await self._dispatch(message))
        except p.ProtocolError as exc:
            return p.encode(p.error_from_exception(exc, request_id))
        except ObservationError as exc:
            return p.encode(p.ErrorMessage(p.ErrorCode.INVALID_FIELD, str(exc), request_id))
        except CheckpointError as exc:
            return p.encode(p.ErrorMessage(p.ErrorCode.BAD_REQUEST, str(exc), request_id))
        except Exception as exc:  # the worker must survive anything one request does
            log.exception("request %d failed", request_id)
            return p.encode(p.ErrorMessage(p.ErrorCode.INTERNAL, f"{type(exc).__name__}: {exc}", request_id))

    async def _dispatch(self, message: p.Message) -> p.Message:
        loop = asyncio.get_running_loop()
        policy = self.policy  # requests keep the model they started with across a reload
        match message:
            case p.InferRequest(request_id=rid, observation=obs):
                t0 = time.perf_counter()
                chunk = await loop.run_in_executor(self._infer_pool, policy.infer_stacked, obs)
                timings = {**chunk.timings_ms, "server_ms": (time.perf_counter() - t0) * 1000.0}
                return p.InferReply(
                    rid, chunk.actions, chunk.confidence, 1.0 - chunk.confidence, timings, chunk.checkpoint_id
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
                new = await loop.run_in_executor(
                    self._load_pool, LocalDiffusionPolicy.from_checkpoint, Path(path), self.config.device
                )
                self.policy = new
                log.info("loaded checkpoint %s from %s", new.spec.checkpoint_id, path)
                return p.Ack(rid, new.spec.checkpoint_id)
            case _:
                raise p.UnknownMessageType(f"the worker does not answer {message.TYPE!r}")

    async def _answer_openpi(self, payload: dict[Any, Any]) -> bytes:
        policy = self.policy
        observation: dict[str, Any] = {}
        for key, shape in policy.spec.observation_shapes.items():
            value = payload.get(key)
            if not isinstance(value, np.ndarray):
                raise ObservationError(f"openpi frame: {key!r} must be an array of shape (T_o, *{shape})")
            observation[key] = value[None] if value.ndim == len(shape) else value
        t0 = time.perf_counter()
        chunk = await asyncio.get_running_loop().run_in_executor(
            self._infer_pool, policy.infer_stacked, observation
        )
        timing = {"infer_ms": (time.perf_counter() - t0) * 1000.0, **chunk.timings_ms}
        return p.packb({"actions": chunk.actions, "confidence": chunk.confidence, "server_timing": timing})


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
