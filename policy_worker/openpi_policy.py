"""``server.core.policy.Policy`` over an openpi policy server (openpi's own, or this worker).

The station drives it as it drives ``RemotePolicy``: the chunk broker calls ``infer(history)``
with the last ``spec.obs_history`` observations and executes ``spec.n_action_steps`` actions of
each chunk before replanning. The protocol and the observation-key mapping are
``policy_worker.openpi_compat``'s; the client is written here on ``websockets.sync`` rather than
taken from ``openpi_client.WebsocketClientPolicy``, which waits for a reply without a timeout
(a hung server would stall the broker thread for good) and connects in its constructor. The
frames are the same bytes (``server.core.msgpack_arrays`` encodes arrays in
``msgpack_numpy``'s layout, and validates what it decodes); ``tests/interop`` drives this
class against servers openpi's own client is tested against.

* Time-outs and reconnection: each request waits at most ``timeout_s``. openpi's replies carry no
  request id, so a late reply could be taken for the next request's: after a time-out the
  connection is dropped, and the next request opens a new one. A dropped connection is reopened
  once per request (``reconnect``). Errors are typed: ``PolicyConnectionError``,
  ``PolicyTimeout``, ``RemotePolicyError`` (a text frame: the server's error, openpi's convention).
* Spec: when the server is this worker (its metadata is a ``ServerMetadata``), horizon, T_a,
  T_o and observation shapes come from it; otherwise from :class:`OpenPiLink` and the station.
* Actions must be in the station's normalised action space ((H, A), each axis in [-1, 1], as the
  project's episodes record them): a policy trained on other units is not usable as is. Values
  outside [-1, 1] are clipped and ``warning()`` says so.
* Confidence C: from ``confidence`` (an ``ObservationConfidence``: the project's kNN over the
  policy's own observation vectors, the paper's u_hat normalisation) when given; else the
  ``"confidence"`` the server reports (this worker: its embedding kNN); else C = 1, and
  ``warning()`` says that the arbitration sees a policy that is always confident.
* ``reset()`` sends nothing: openpi's protocol has no reset, and neither server keeps state per
  episode.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection

from policy_worker.client import open_policy_socket
from policy_worker.errors import PolicyConnectionError, PolicyTimeout, RemotePolicyError
from policy_worker.openpi_compat import OpenPiLink, actions_from_reply, reply_confidence
from server.core import protocol as p
from server.core.policy import ActionChunk, Observation, Policy, PolicySpec

if TYPE_CHECKING:
    from policy_worker.observation_confidence import ObservationConfidence

FIXED_CONFIDENCE_WARNING = (
    "confidence fixed at C = 1: the openpi policy exposes no embedding and the station has no "
    "observation kNN (worker.confidence_knn), so the arbitration sees a policy that is always confident"
)


class OpenPiPolicy(Policy):
    """A ``Policy`` whose chunks come from an openpi policy server at ``url``."""

    def __init__(
        self,
        url: str,
        action_dim: int,
        link: OpenPiLink | None = None,
        *,
        api_key: str | None = None,
        confidence: ObservationConfidence | None = None,
        observation_shapes: Mapping[str, tuple[int, ...]] | None = None,
        timeout_s: float = 2.0,
        connect_timeout_s: float = 5.0,
        reconnect: bool = True,
        max_frame_bytes: int = p.DEFAULT_MAX_FRAME_BYTES,
    ) -> None:
        if timeout_s <= 0 or connect_timeout_s <= 0:
            raise ValueError("timeouts must be positive")
        if action_dim < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        self.url = url
        self.action_dim = action_dim
        self.link = link or OpenPiLink()
        self.api_key = api_key
        self.observation_confidence = confidence
        self.timeout_s = timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.reconnect = reconnect
        self.max_frame_bytes = max_frame_bytes
        self._shapes = dict(observation_shapes or {})
        self._lock = threading.Lock()
        self._conn: ClientConnection | None = None
        self._metadata: dict[str, Any] | None = None
        self._server_confidence = False  # the last reply carried a usable "confidence"
        self._replied = False
        self._clipped = 0  # action values clipped in the last chunk
        self._spec_cache: tuple[dict[str, Any], PolicySpec] | None = None

    # ---------------------------------------------------------------- connection

    def connect(self) -> dict[str, Any]:
        """Open the connection (if needed) and return the server's metadata map."""
        with self._lock:
            return self._connect_locked()

    def _connect_locked(self) -> dict[str, Any]:
        if self._conn is not None and self._metadata is not None:
            return self._metadata
        conn, first = open_policy_socket(self.url, self.api_key, self.connect_timeout_s, self.max_frame_bytes)
        try:
            if isinstance(first, str):
                raise p.MalformedFrame(f"a text frame: {first[:300]}")
            metadata = p.unpackb(first, self.max_frame_bytes)
            if not isinstance(metadata, dict):
                raise p.MalformedFrame(f"metadata must be a map, got {type(metadata).__name__}")
        except p.ProtocolError as exc:
            conn.close()
            raise PolicyConnectionError(f"{self.url} sent no valid openpi metadata: {exc}") from exc
        self._conn, self._metadata = conn, metadata
        return metadata

    def _drop(self) -> None:
        if self._conn is not None:
            self._conn.close()
        self._conn = None

    def close(self) -> None:
        with self._lock:
            self._drop()

    def __enter__(self) -> OpenPiPolicy:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def check_alive(self) -> None:
        """Connect if needed and wait for a websocket pong within ``timeout_s``."""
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

    # ---------------------------------------------------------------- requests

    def _request(self, frame: bytes) -> dict[str, Any]:
        with self._lock:
            attempts = 2 if self.reconnect else 1
            for attempt in range(attempts):
                self._connect_locked()
                try:
                    return self._roundtrip(frame)
                except (ConnectionClosed, OSError) as exc:
                    self._drop()
                    if attempt == attempts - 1:
                        raise PolicyConnectionError(f"connection to {self.url} lost: {exc}") from exc
            raise AssertionError("unreachable")  # pragma: no cover

    def _roundtrip(self, frame: bytes) -> dict[str, Any]:
        assert self._conn is not None
        self._conn.send(frame)
        try:
            reply = self._conn.recv(timeout=self.timeout_s)
        except TimeoutError as exc:
            self._drop()  # no request ids: a late reply must not answer the next request
            raise PolicyTimeout(f"{self.url} sent no actions within {self.timeout_s} s") from exc
        if isinstance(reply, str):  # openpi's convention: the error as text, then the server closes
            self._drop()
            raise RemotePolicyError(
                p.ErrorCode.INTERNAL.value, f"the openpi server failed: {reply.strip()[-2000:]}"
            )
        try:
            decoded = p.unpackb(reply, self.max_frame_bytes)
        except p.ProtocolError as exc:
            raise RemotePolicyError(exc.code, f"undecodable reply: {exc}") from exc
        if not isinstance(decoded, dict):
            raise RemotePolicyError(
                p.ErrorCode.PROTOCOL_ERROR.value, f"a reply is a map, got {type(decoded).__name__}"
            )
        return decoded

    # ---------------------------------------------------------------- Policy

    @property
    def spec(self) -> PolicySpec:
        meta = self.connect()
        cached = self._spec_cache
        if cached is None or cached[0] is not meta:  # a new connection may be a reloaded server
            cached = (meta, self._spec_from(meta))
            self._spec_cache = cached
        return cached[1]

    def _spec_from(self, meta: dict[str, Any]) -> PolicySpec:
        if meta.get("type") == p.ServerMetadata.TYPE:  # this worker: its own figures
            try:
                worker = p.decode_payload(meta)
            except p.ProtocolError as exc:
                raise RemotePolicyError(exc.code, f"{self.url} sent bad metadata: {exc}") from exc
            assert isinstance(worker, p.ServerMetadata)
            return PolicySpec(
                action_dim=worker.action_dim,
                horizon=worker.horizon,
                n_action_steps=worker.n_action_steps,
                obs_history=worker.obs_history,
                observation_shapes=dict(worker.observation_shapes),
                name=f"openpi:{worker.policy_name}",
                checkpoint_id=worker.checkpoint_id,
            )
        return PolicySpec(
            action_dim=self.action_dim,
            horizon=self.link.n_action_steps,  # openpi says H only with the first chunk
            n_action_steps=self.link.n_action_steps,
            obs_history=self.link.obs_history,
            observation_shapes=self._shapes,
            name="openpi",
            checkpoint_id=str(meta.get("checkpoint_id", "")) or "openpi",
        )

    def infer(self, history: list[Observation]) -> ActionChunk:
        if not history:
            raise ValueError("history must hold at least one observation")
        spec = self.spec
        if spec.action_dim != self.action_dim:
            raise RemotePolicyError(
                p.ErrorCode.PROTOCOL_ERROR.value,
                f"the server's policy has action_dim {spec.action_dim}, the station {self.action_dim}",
            )
        link = self.link
        if spec.obs_history != link.obs_history:
            link = dataclasses.replace(link, obs_history=spec.obs_history)
        t0 = time.perf_counter()
        request = p.packb(link.to_openpi(history))
        reply = self._request(request)
        roundtrip_ms = (time.perf_counter() - t0) * 1000.0
        actions = actions_from_reply(reply, self.action_dim)
        clipped = np.clip(actions, -1.0, 1.0)
        self._clipped = int(np.count_nonzero(clipped != actions))
        timings = {"roundtrip_ms": roundtrip_ms, **_server_timings(reply)}
        t1 = time.perf_counter()
        confidence, distance, bounds = self._confidence(history[-1], reply)
        timings["knn_ms"] = (time.perf_counter() - t1) * 1000.0
        self._replied = True
        return ActionChunk(
            clipped, confidence, timings, spec.checkpoint_id, knn_distance=distance, knn_bounds=bounds
        )

    def _confidence(
        self, observation: Observation, reply: Mapping[str, Any]
    ) -> tuple[float, float | None, tuple[float, float] | None]:
        knn = self.observation_confidence
        if knn is not None:
            distance = knn.distance(observation)
            low, high = knn.bounds
            return float(np.clip(1.0 - (distance - low) / (high - low), 0.0, 1.0)), distance, (low, high)
        reported = reply_confidence(reply)
        self._server_confidence = reported is not None
        return (1.0 if reported is None else reported), None, None

    def confidence(self, observation: Observation) -> float:
        """C of one observation: the observation kNN's; without one 1.0 (openpi has no such request)."""
        if self.observation_confidence is not None:
            return self.observation_confidence.confidence(observation)
        return 1.0

    def warning(self) -> str:
        """What the station shows beside the policy: a confidence fixed at 1, clipped actions."""
        parts = []
        meta = self._metadata
        reports_c = (self._replied and self._server_confidence) or (
            not self._replied and meta is not None and meta.get("type") == p.ServerMetadata.TYPE
        )  # this worker reports its C with every chunk
        if self.observation_confidence is None and not reports_c:
            parts.append(FIXED_CONFIDENCE_WARNING)
        if self._clipped:
            parts.append(f"{self._clipped} action values of the last chunk were outside [-1, 1] and clipped")
        return "; ".join(parts)


def _server_timings(reply: Mapping[str, Any]) -> dict[str, float]:
    """The numbers of the reply's ``server_timing`` and ``policy_timing`` maps, as ``server_<name>``
    and ``policy_<name>``."""
    out: dict[str, float] = {}
    for group in ("server_timing", "policy_timing"):
        values = reply.get(group)
        if not isinstance(values, dict):
            continue
        for name, value in values.items():
            if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
                out[f"{group.split('_')[0]}_{name}"] = float(value)
    return out
