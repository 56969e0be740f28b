"""A thin, torch-free websocket client of the policy worker implementing ``server.core.policy.Policy``.

Synchronous (``websockets.sync``), so the server's chunk-broker thread can call it directly; one
lock serialises requests. The API key, when given, goes in the opening handshake as
``Authorization: Api-Key <key>`` (``server.core.worker_auth``). Each request waits at most
``timeout_s`` for the reply with its ``request_id`` (late replies to abandoned requests are
skipped). A dropped connection is reopened once per request (``reconnect``). Failures raise
typed errors: ``PolicyConnectionError``, ``PolicyTimeout``, ``RemotePolicyError`` (carrying the
worker's ``ErrorCode`` value).
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from policy_worker.errors import PolicyConnectionError, PolicyTimeout, RemotePolicyError
from server.core import protocol as p
from server.core.policy import ActionChunk, Observation, Policy, PolicySpec
from server.core.worker_auth import auth_headers


def open_policy_socket(
    url: str, api_key: str | None, timeout_s: float, max_frame_bytes: int
) -> tuple[ClientConnection, bytes | str]:
    """A websocket to a policy server (ours or openpi's) and the first frame it sends, its
    metadata; every way that can fail is a ``PolicyConnectionError`` naming ``url``."""
    try:
        conn = connect(
            url,
            additional_headers=auth_headers(api_key) or None,
            open_timeout=timeout_s,
            max_size=2 * max_frame_bytes,
            compression=None,
        )
    except InvalidStatus as exc:
        raise PolicyConnectionError(f"{url} refused the connection: HTTP {exc.response.status_code}") from exc
    except (OSError, InvalidHandshake, TimeoutError) as exc:
        raise PolicyConnectionError(f"cannot connect to {url}: {exc}") from exc
    try:
        return conn, conn.recv(timeout=timeout_s)
    except (TimeoutError, ConnectionClosed) as exc:
        conn.close()
        raise PolicyConnectionError(f"{url} sent no metadata: {exc}") from exc


class RemotePolicy(Policy):
    """``Policy`` over ``ws://host:port`` of a ``blendagger worker``."""

    def __init__(
        self,
        url: str,
        api_key: str | None = None,
        timeout_s: float = 2.0,
        connect_timeout_s: float = 5.0,
        reconnect: bool = True,
        max_frame_bytes: int = p.DEFAULT_MAX_FRAME_BYTES,
    ) -> None:
        if timeout_s <= 0 or connect_timeout_s <= 0:
            raise ValueError("timeouts must be positive")
        self.url = url
        self.api_key = api_key
        self.timeout_s = timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.reconnect = reconnect
        self.max_frame_bytes = max_frame_bytes
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._conn: ClientConnection | None = None
        self._metadata: p.ServerMetadata | None = None

    # ---------------------------------------------------------------- connection

    def connect(self) -> p.ServerMetadata:
        """Open the connection (if needed) and return the worker's metadata."""
        with self._lock:
            return self._connect_locked()

    def _connect_locked(self) -> p.ServerMetadata:
        if self._conn is not None and self._metadata is not None:
            return self._metadata
        conn, first = open_policy_socket(self.url, self.api_key, self.connect_timeout_s, self.max_frame_bytes)
        try:
            metadata = p.decode_as(p.ServerMetadata, first if isinstance(first, bytes) else first.encode())
        except p.ProtocolError as exc:
            conn.close()
            raise PolicyConnectionError(f"{self.url} sent no valid metadata: {exc}") from exc
        self._conn, self._metadata = conn, metadata
        return metadata

    def close(self) -> None:
        with self._lock:
            if self._conn is not None:
                self._conn.close()
            self._conn = None

    def __enter__(self) -> RemotePolicy:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- requests

    def _request(self, build: Any) -> p.Message:
        with self._lock:
            attempts = 2 if self.reconnect else 1
            for attempt in range(attempts):
                self._connect_locked()
                request_id = next(self._ids)
                try:
                    return self._roundtrip(build(request_id), request_id)
                except (ConnectionClosed, OSError) as exc:
                    self._drop()
                    if attempt == attempts - 1:
                        raise PolicyConnectionError(f"connection to {self.url} lost: {exc}") from exc
            raise AssertionError("unreachable")  # pragma: no cover

    def warning(self) -> str:
        """The worker's standing caveat about its policy (its metadata's ``warning``), "" before
        the first connection. No I/O: the metadata came with the connection."""
        return self._metadata.warning if self._metadata is not None else ""

    def check_alive(self) -> None:
        """Connect if needed and wait for a websocket pong within ``timeout_s``; raises
        ``PolicyConnectionError`` or ``PolicyTimeout`` when the worker is not there."""
        with self._lock:
            self._connect_locked()
            assert self._conn is not None
            try:
                pong = self._conn.ping()
            except (ConnectionClosed, OSError) as exc:
                self._drop()
                raise PolicyConnectionError(f"connection to {self.url} lost: {exc}") from exc
            if not pong.wait(self.timeout_s):
                self._drop()
                raise PolicyTimeout(f"{self.url} answered no ping within {self.timeout_s} s")

    def _drop(self) -> None:
        if self._conn is not None:
            self._conn.close()
        self._conn = None

    def _roundtrip(self, message: p.Message, request_id: int) -> p.Message:
        assert self._conn is not None
        self._conn.send(p.encode(message))
        deadline = time.monotonic() + self.timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise PolicyTimeout(f"no reply to {message.TYPE} #{request_id} within {self.timeout_s} s")
            try:
                frame = self._conn.recv(timeout=left)
            except TimeoutError:
                continue
            if isinstance(frame, str):
                continue
            try:
                reply = p.decode(frame, self.max_frame_bytes)
            except p.ProtocolError as exc:
                raise RemotePolicyError(exc.code, f"undecodable reply: {exc}") from exc
            if isinstance(reply, p.ErrorMessage) and reply.request_id in (request_id, -1):
                raise RemotePolicyError(reply.code.value, reply.message)
            if getattr(reply, "request_id", None) == request_id:
                return reply  # replies to earlier, timed-out requests are skipped

    def _expect(self, reply: p.Message, cls: type[p.M]) -> p.M:
        if not isinstance(reply, cls):
            raise RemotePolicyError(
                p.ErrorCode.PROTOCOL_ERROR.value, f"expected {cls.TYPE}, got {reply.TYPE}"
            )
        return reply

    # ---------------------------------------------------------------- Policy

    @property
    def spec(self) -> PolicySpec:
        m = self.connect()
        return PolicySpec(
            action_dim=m.action_dim,
            horizon=m.horizon,
            n_action_steps=m.n_action_steps,
            obs_history=m.obs_history,
            observation_shapes=dict(m.observation_shapes),
            name=m.policy_name,
            checkpoint_id=m.checkpoint_id,
        )

    def infer(self, history: list[Observation]) -> ActionChunk:
        if not history:
            raise ValueError("history must hold at least one observation")
        stacked = {k: np.stack([np.asarray(o[k]) for o in history]) for k in history[0]}
        return self.infer_stacked(stacked)

    def infer_stacked(self, observation: Mapping[str, Any]) -> ActionChunk:
        """``observation[key]`` (T, *shape), oldest first."""
        t0 = time.perf_counter()
        reply = self._expect(self._request(lambda rid: p.InferRequest(rid, dict(observation))), p.InferReply)
        timings = {**reply.timings_ms, "roundtrip_ms": (time.perf_counter() - t0) * 1000.0}
        return ActionChunk(
            np.asarray(reply.actions, dtype=np.float64),
            reply.confidence,
            timings,
            reply.checkpoint_id,
            knn_distance=reply.knn_distance,
            knn_bounds=reply.knn_bounds,
        )

    def confidence(self, observation: Observation) -> float:
        obs = {k: np.asarray(v) for k, v in observation.items()}
        reply = self._expect(self._request(lambda rid: p.ConfidenceRequest(rid, obs)), p.ConfidenceReply)
        return reply.confidence

    def reset(self) -> None:
        self._expect(self._request(p.ResetRequest), p.Ack)

    def load(self, checkpoint_path: str) -> str:
        """Ask the worker to hot-load a checkpoint (a path on its machine); returns the new id."""
        ack = self._expect(self._request(lambda rid: p.LoadRequest(rid, checkpoint_path)), p.Ack)
        with self._lock:
            if self._metadata is not None:
                self._metadata = replace(self._metadata, checkpoint_id=ack.detail)
        return ack.detail
