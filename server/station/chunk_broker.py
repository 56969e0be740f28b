"""The chunk broker: buffers a policy's action chunks so the control loop never waits on inference.

The loop calls :meth:`ChunkBroker.step` once per tick with that tick's observation; it returns the
policy's action for the tick at once (never blocks in real-time mode). Behind it one worker
thread calls the wrapped :class:`~server.core.policy.Policy` (a remote worker client, usually):

* The next chunk is requested ``lead`` ticks before the current chunk's replan point
  (``replan_every`` executed actions), lead = ceil(slowest recent latency / period) + margin,
  so it arrives in time.
* Latency compensation: a chunk answers the observation of its request tick ``b``
  (``actions[0]`` is for tick ``b``); at tick ``t`` the broker uses ``actions[t - b]``, skipping
  the actions already in the past when the reply arrived.
* A new chunk takes over at the old chunk's replan point (or at once when the old one has run
  out), so the robot replans every ``replan_every`` executed actions.
* Failure: an exception or a reply outstanding longer than ``request_timeout_s`` is a failure.
  With ``hold_on_failure`` (default) the buffered chunk is dropped at once, so from the next
  tick the step has no action and the loop holds the robot (a dead policy's plan is not replayed
  open loop); otherwise the buffer is used up first. ``hold_reason`` says why. Requests are
  retried with exponential backoff; the wrapped client is expected to reconnect on its next
  call, so the broker recovers by itself when the worker returns.

``BrokerConfig.synchronous`` (non-real-time stepping) infers inline at the replan point, so a
run is a pure function of the seed: deterministic tests and simulation experiments.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.core.policy import ActionChunk, Observation, Policy, PolicySpec
from server.station.settings import BrokerConfig

FloatArray = npt.NDArray[np.float64]


class ChunkBrokerError(RuntimeError):
    """Base of chunk-broker errors."""


@dataclass(frozen=True)
class PolicyStep:
    """The policy's contribution to one tick."""

    action: FloatArray | None  # (A,), None when no chunk covers this tick (the robot holds)
    confidence: float  # C in [0, 1] of the chunk in use (0 without one)
    hold_reason: str  # why there is no action ("" when there is one)
    planned: FloatArray  # (k, A) the chunk's actions from this tick on
    latency_s: float  # the latest measured inference latency
    checkpoint_id: str
    knn_distance: float = math.nan  # raw k-th-neighbour distance behind ``confidence`` (NaN: unknown)
    knn_bounds: tuple[float, float] = (math.nan, math.nan)  # (lo, hi) that normalised it

    @property
    def available(self) -> bool:
        return self.action is not None


@dataclass(frozen=True)
class _Chunk:
    base_tick: int  # tick of the request's newest observation: actions[0] is for it
    actions: FloatArray  # (horizon, A)
    confidence: float
    checkpoint_id: str
    knn_distance: float = math.nan
    knn_bounds: tuple[float, float] = (math.nan, math.nan)

    def action_at(self, tick: int) -> FloatArray | None:
        index = tick - self.base_tick
        if 0 <= index < self.actions.shape[0]:
            action: FloatArray = self.actions[index]
            return action
        return None


@dataclass(frozen=True)
class _Reply:
    request_tick: int
    chunk: ActionChunk | None
    error: str
    latency_s: float
    epoch: int


class ChunkBroker(Policy):
    """Buffers chunks of ``policy`` for the control loop; a ``Policy`` itself (``infer`` passes through)."""

    def __init__(
        self,
        policy: Policy,
        config: BrokerConfig,
        period_s: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.policy = policy
        self.config = config
        self.period_s = period_s
        self._clock = clock
        self._call_lock = threading.Lock()  # every call into ``policy`` holds it
        self._cond = threading.Condition()
        self._job: tuple[int, list[Observation], int] | None = None  # (tick, history, epoch)
        self._reply: _Reply | None = None
        self._reset_wanted = False
        self._stopping = False
        self._thread: threading.Thread | None = None
        self._spec = policy.spec  # cached: a remote policy's spec may need the network
        self._history: deque[Observation] = deque(maxlen=max(1, self._spec.obs_history))
        self._chunk: _Chunk | None = None
        self._pending: _Chunk | None = None
        self._outstanding_since: float | None = None
        self._timed_out = False
        self._epoch = 0
        self._latency_s = config.initial_latency_s
        self._recent_latencies_s: deque[float] = deque(maxlen=config.latency_window)
        self._last_error = ""
        self._retry_at_s = 0.0
        self._backoff_s = config.retry_backoff_s
        self.n_requests = 0
        self.n_failures = 0
        self.n_late_chunks = 0
        self.n_replies = 0  # successful chunk replies
        self.last_reply_latency_s = 0.0

    # ---------------------------------------------------------------- Policy interface

    @property
    def spec(self) -> PolicySpec:
        return self._spec

    @property
    def checkpoint_id(self) -> str:
        """The checkpoint of the chunk in use (after a hot reload, the new one)."""
        return self._chunk.checkpoint_id if self._chunk is not None else self._spec.checkpoint_id

    def infer(self, history: list[Observation]) -> ActionChunk:
        with self._call_lock:
            return self.policy.infer(history)

    def confidence(self, observation: Observation) -> float:
        with self._call_lock:
            return self.policy.confidence(observation)

    def warning(self) -> str:
        """The policy's standing caveat (``Policy.warning``); never raises into the loop."""
        try:
            return self.policy.warning()
        except Exception as exc:  # a policy's bug must not stop the snapshots
            return f"policy warning() failed: {type(exc).__name__}: {exc}"

    def reset(self) -> None:
        """Start a new episode: forget history and chunks; the policy is reset before the next chunk."""
        with self._cond:
            self._epoch += 1
            self._job = None
            self._reply = None
            self._reset_wanted = True
            self._cond.notify_all()
        self._history.clear()
        self._chunk = None
        self._pending = None
        self._outstanding_since = None
        self._retry_at_s = 0.0
        self._backoff_s = self.config.retry_backoff_s
        if self.config.synchronous or self._thread is None:
            self._run_reset()

    def close(self) -> None:
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        with self._call_lock:
            self.policy.close()

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        if self.config.synchronous or self._thread is not None:
            return
        self._thread = threading.Thread(target=self._worker, name="chunk-broker", daemon=True)
        self._thread.start()

    @property
    def replan_every(self) -> int:
        return self.config.replan_every or max(1, self._spec.n_action_steps)

    @property
    def lead_ticks(self) -> int:
        """How many ticks before the replan point the next request goes out.

        Sized on the slowest of the recent replies (not the mean), so a latency spike still
        lands before the buffered chunk runs out.
        """
        worst_s = max(self._recent_latencies_s, default=self.config.initial_latency_s)
        return math.ceil(worst_s / self.period_s) + self.config.margin_ticks

    @property
    def latency_s(self) -> float:
        """The inference latency EMA (s)."""
        return self._latency_s

    @property
    def connected(self) -> bool:
        return not self._last_error

    @property
    def last_error(self) -> str:
        return self._last_error

    # ---------------------------------------------------------------- the loop's side

    def prime(self, tick: int, observation: Observation) -> bool:
        """Blocking: fetch the first chunk of an episode (before real-time ticking starts)."""
        self._push(observation)
        deadline = self._clock() + self.config.first_chunk_timeout_s
        while self._chunk is None and self._clock() < deadline:
            if self.config.synchronous:
                self._infer_inline(tick)
                if self._chunk is None:
                    return False
                break
            self._collect(tick)
            if self._chunk is not None:
                break
            if self._outstanding_since is None and self._clock() >= self._retry_at_s:
                self._post(tick)
            with self._cond:
                self._cond.wait(timeout=0.01)
        return self._chunk is not None

    def step(self, tick: int, observation: Observation, already_pushed: bool = False) -> PolicyStep:
        """The policy's action for ``tick``; never waits for inference unless synchronous."""
        if not already_pushed:
            self._push(observation)
        now_s = self._clock()
        if self.config.synchronous:
            if self._needs_request(tick, lead=0):
                self._infer_inline(tick)
        else:
            self._collect(tick)
            if (
                self._outstanding_since is None
                and now_s >= self._retry_at_s
                and self._needs_request(tick, lead=self.lead_ticks)
            ):
                self._post(tick)
            elif (
                self._outstanding_since is not None
                and not self._timed_out
                and now_s - self._outstanding_since > self.config.request_timeout_s
            ):
                self._timed_out = True
                self._fail(f"no reply from the policy within {self.config.request_timeout_s:.1f} s")
        self._maybe_switch(tick)
        chunk = self._chunk
        action = chunk.action_at(tick) if chunk is not None else None
        if action is None:
            planned = np.zeros((0, self.spec.action_dim))
            reason = self._hold_reason(chunk)
            return PolicyStep(None, 0.0, reason, planned, self._latency_s, "")
        assert chunk is not None
        planned = chunk.actions[tick - chunk.base_tick :]
        return PolicyStep(
            action,
            chunk.confidence,
            "",
            planned,
            self._latency_s,
            chunk.checkpoint_id,
            chunk.knn_distance,
            chunk.knn_bounds,
        )

    # ---------------------------------------------------------------- internals

    def _push(self, observation: Observation) -> None:
        if not self._history:
            for _ in range(self._history.maxlen or 1):
                self._history.append(observation)  # pad the first history with the first frame
        else:
            self._history.append(observation)

    def _needs_request(self, tick: int, lead: int) -> bool:
        if self._pending is not None:
            return False
        chunk = self._chunk
        if chunk is None:
            return True
        switch_tick = chunk.base_tick + self.replan_every
        return tick >= switch_tick - lead or chunk.action_at(tick) is None

    def _maybe_switch(self, tick: int) -> None:
        pending = self._pending
        if pending is None:
            return
        chunk = self._chunk
        if chunk is None or tick >= chunk.base_tick + self.replan_every or chunk.action_at(tick) is None:
            if pending.action_at(tick) is None and tick >= pending.base_tick:
                self.n_late_chunks += 1  # it arrived after its whole horizon: useless
                self._pending = None
                return
            self._chunk = pending
            self._pending = None

    def _hold_reason(self, chunk: _Chunk | None) -> str:
        if self._last_error:
            return f"policy unavailable: {self._last_error}"
        if chunk is None:
            return "waiting for the first policy chunk"
        reason = "policy chunk exhausted (inference too slow)"
        if self.n_late_chunks:  # the figures after the second colon (the footer keeps the first two)
            lasts_s = self._spec.horizon * self.period_s
            reason += (
                f": late chunks dropped: each arrived after its horizon, the last reply took "
                f"{self.last_reply_latency_s:.2f} s, a chunk lasts {lasts_s:.2f} s "
                f"({self.n_late_chunks} dropped)"
            )
        return reason

    def _accept(self, reply: _Reply) -> None:
        if reply.chunk is None:
            self._fail(reply.error)
            return
        actions = np.asarray(reply.chunk.actions, dtype=np.float64)
        confidence = float(reply.chunk.confidence)
        dim = self.spec.action_dim
        if (
            actions.ndim != 2
            or actions.shape[1] != dim
            or actions.shape[0] == 0
            or not np.isfinite(actions).all()
            or not (math.isfinite(confidence) and 0.0 <= confidence <= 1.0)
        ):
            self._fail(f"invalid chunk (shape {actions.shape}, confidence {confidence})")
            return
        self.n_replies += 1
        self.last_reply_latency_s = reply.latency_s
        self._recent_latencies_s.append(reply.latency_s)
        lam = self.config.latency_ema
        self._latency_s = lam * self._latency_s + (1.0 - lam) * reply.latency_s
        self._last_error = ""
        self._backoff_s = self.config.retry_backoff_s
        distance, bounds = reply.chunk.knn_distance, reply.chunk.knn_bounds
        new = _Chunk(
            reply.request_tick,
            actions,
            confidence,
            reply.chunk.checkpoint_id,
            math.nan if distance is None else float(distance),
            (math.nan, math.nan) if bounds is None else (float(bounds[0]), float(bounds[1])),
        )
        if self._chunk is None:
            self._chunk = new
        else:
            self._pending = new

    def _fail(self, error: str) -> None:
        self.n_failures += 1
        self._last_error = error or "unknown error"
        if self.config.hold_on_failure:  # no open-loop replay of a dead policy's plan
            self._chunk = None
            self._pending = None
        self._retry_at_s = self._clock() + self._backoff_s
        self._backoff_s = min(self.config.max_backoff_s, 2.0 * self._backoff_s)

    def _infer_inline(self, tick: int) -> None:
        self.n_requests += 1
        started = self._clock()
        try:
            chunk = self.infer(list(self._history))
            reply = _Reply(tick, chunk, "", self._clock() - started, self._epoch)
        except Exception as exc:  # a failing policy holds the robot; it never kills the loop
            reply = _Reply(tick, None, f"{type(exc).__name__}: {exc}", self._clock() - started, self._epoch)
        self._accept(reply)
        self._maybe_switch(tick)

    def _post(self, tick: int) -> None:
        with self._cond:
            self._job = (tick, list(self._history), self._epoch)
            self._cond.notify_all()
        self._outstanding_since = self._clock()
        self._timed_out = False
        self.n_requests += 1

    def _collect(self, tick: int) -> None:
        with self._cond:
            reply = self._reply
            self._reply = None
        if reply is None:
            return
        self._outstanding_since = None
        if reply.epoch == self._epoch:
            self._accept(reply)

    def _run_reset(self) -> None:
        try:
            with self._call_lock:
                self.policy.reset()
        except Exception as exc:  # a dead worker is reported by the next infer
            self._last_error = f"reset failed: {type(exc).__name__}: {exc}"

    def _heartbeat(self, epoch: int) -> None:
        """An idle check of the policy (broker thread, never the loop's): a failure is reported
        like a failed request; the next success clears it."""
        try:
            with self._call_lock:
                self.policy.check_alive()
        except Exception as exc:
            error = f"{type(exc).__name__}: {exc}"
            with self._cond:
                if epoch == self._epoch and self._job is None:
                    self._last_error = f"heartbeat failed: {error}"
            return
        with self._cond:
            if self._last_error.startswith("heartbeat failed"):
                self._last_error = ""

    def _worker(self) -> None:
        while True:
            with self._cond:
                idle_since = self._clock()
                while not self._stopping and self._job is None and not self._reset_wanted:
                    beat = self.config.heartbeat_s
                    if beat > 0 and self._clock() - idle_since >= beat:
                        break
                    self._cond.wait(timeout=beat if beat > 0 else None)
                if self._stopping:
                    return
                if self._job is None and not self._reset_wanted:
                    heartbeat_epoch = self._epoch
                    self._cond.release()
                    try:
                        self._heartbeat(heartbeat_epoch)
                    finally:
                        self._cond.acquire()
                    continue
                reset = self._reset_wanted
                self._reset_wanted = False
                job = self._job
                self._job = None
            if reset:
                self._run_reset()
            if job is None:
                continue
            tick, history, epoch = job
            started = self._clock()
            try:
                chunk = self.infer(history)
                reply = _Reply(tick, chunk, "", self._clock() - started, epoch)
            except Exception as exc:  # reported to the loop as a hold reason
                reply = _Reply(tick, None, f"{type(exc).__name__}: {exc}", self._clock() - started, epoch)
            with self._cond:
                if epoch == self._epoch:
                    self._reply = reply
                else:
                    self._reply = _Reply(tick, None, "", 0.0, epoch)  # lets the loop post again
                self._cond.notify_all()
