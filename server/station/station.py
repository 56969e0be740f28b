"""A station: one robot adapter, one policy (behind a chunk broker), the control loop, the recorder.

No FastAPI here: HTTP and websocket handlers (``server.lab.api``), the lab's REST routers and the
experiment runner all drive a station through these methods. Every method that changes the
robot's situation is posted to the loop thread and waits for it (``command_timeout_s``), so
the adapter is only ever used by the loop thread; callers in an event loop should run them in a
thread pool. ``snapshot`` and ``submit_operator_input`` never wait.

Cameras (an optional :class:`~server.station.camera_hub.CameraHub`) are the station's: started
after the robot connects and before the loop, closed after the loop stops; their frames are
observations (``<name>_image``) recorded as JPEG (episode format version 2).

Real-time stations (``LoopConfig.realtime``) tick on their own thread after ``start``. With
``realtime=False`` no thread is started: :meth:`run_episode` ticks as fast as possible on the
caller's thread through the same :meth:`ControlLoop.tick` (simulation experiments, tests).
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import replace
from pathlib import Path
from typing import Any

from robot_adapters.base import AdapterError, RobotAdapter
from server.core.arbitration import TrainingTarget, mode_from_name
from server.core.arbitration_record import arbitration_metadata
from server.core.episode_format import (
    EpisodeFormatError,
    EpisodeHeader,
    EpisodeSource,
    TickRecord,
    validate_header,
)
from server.core.episode_metadata import ARBITRATION
from server.core.episode_validation import MAX_REASON_CHARS, validate_reason
from server.core.policy import Policy
from server.core.protocol import OperatorInput, StateSnapshot
from server.station.camera_hub import CameraHub, CameraHubError
from server.station.chunk_broker import ChunkBroker
from server.station.control_loop import ControlLoop, ControlLoopError
from server.station.health import HealthReport, assess
from server.station.loop_types import EpisodeSummary, TickObserver
from server.station.operator_session import InputOutcome, OperatorSessions
from server.station.recorder import EpisodeListener, Recorder
from server.station.settings import StationConfig

log = logging.getLogger(__name__)


class StationError(RuntimeError):
    """A station request that cannot be carried out; the message says what to do."""


class StationInputError(StationError):
    """A request with a value the station refuses (an id, seed, metadata or reason); fix the input."""


class RecorderUnavailable(StationError):
    """The recorder cannot record now (its health says why); new episodes are refused until it can."""


class Station:
    """Composition of adapter, broker, operator sessions, recorder and control loop."""

    def __init__(
        self,
        config: StationConfig,
        adapter: RobotAdapter,
        policy: Policy,
        recorder_dir: Path | None = None,
        observer: TickObserver | None = None,
        command_timeout_s: float = 30.0,
        clock: Callable[[], float] = time.monotonic,
        cameras: CameraHub | None = None,
    ) -> None:
        if recorder_dir is not None and recorder_dir != config.recorder_dir:
            config = replace(config, recorder_dir=recorder_dir)
        if policy.spec.action_dim != config.arbitration.groups.action_dim:
            raise StationError(
                f"policy action_dim {policy.spec.action_dim} != arbitration action_dim "
                f"{config.arbitration.groups.action_dim}"
            )
        self.config = config
        self.adapter = adapter
        self.cameras = cameras if cameras is not None and len(cameras) else None
        self.command_timeout_s = command_timeout_s
        self._clock = clock  # monotonic seconds; injectable for deterministic tests
        self.sessions = OperatorSessions(config.operator)
        self.recorder = Recorder(config.recorder_dir, config.flush_interval_s, config.recorder)
        self.broker = ChunkBroker(policy, config.broker, config.loop.period_s, clock)
        self._snapshot_cond = threading.Condition()
        self._snapshot: StateSnapshot | None = None
        self._snapshot_seq = 0
        self.loop = ControlLoop(
            adapter,
            self.broker,
            self.sessions,
            self.recorder,
            config,
            self._publish,
            observer,
            clock,
            self.cameras,
        )
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._started = False
        self.recovered: list[Path] = []

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        """Connect the robot, recover interrupted episodes, start broker and loop threads."""
        if self._started:
            return
        self.adapter.connect()
        if self.cameras is not None:
            try:
                self._start_cameras(self.cameras)
            except BaseException:
                self.adapter.close()
                raise
        self.recovered = self.recorder.start()
        self.broker.start()
        self._started = True
        if self.config.loop.realtime:
            if self.config.loop.freeze_gc:
                gc.collect()
                gc.freeze()
            self._stop.clear()
            self._thread = threading.Thread(target=self.loop.run, args=(self._stop,), name="control-loop")
            self._thread.start()
        else:
            self.loop.tick()  # one idle tick: a first snapshot

    def close(self) -> None:
        """Stop the loop (a running episode is closed as interrupted), then everything else."""
        if not self._started:
            return
        self._started = False
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=10.0)
            self._thread = None
        elif self.loop.episode is not None:
            self.loop.end_episode("interrupted", kind="interrupted")
        if self.cameras is not None:
            self.cameras.close()
        self.broker.close()
        self.recorder.close()
        try:
            self.adapter.hold()
        finally:
            self.adapter.close()

    def __enter__(self) -> Station:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- episodes

    def start_episode(
        self,
        *,
        episode_id: str,
        task: str,
        seed: int | None,
        source: EpisodeSource,
        metadata: dict[str, Any],
    ) -> None:
        """Reset the robot and start recording; returns once the header is on disk.

        Raises :class:`StationInputError` for a value the episode format cannot hold (checked
        before the robot moves), :class:`RecorderUnavailable` while the recorder is unhealthy.
        """
        spec = self.adapter.spec
        groups = self.config.arbitration.groups
        camera_shapes = self.cameras.observation_shapes if self.cameras is not None else {}
        camera_metadata = {"cameras": list(self.cameras.names)} if self.cameras is not None else {}
        header = EpisodeHeader(
            episode_id=episode_id,
            source=source,
            task=task,
            mode=self.loop.mode.name,
            action_dim=groups.action_dim,
            group_names=groups.names,
            observation_shapes={**spec.observation_shapes, **camera_shapes},
            control_rate_hz=self.config.loop.control_rate_hz,
            seed=seed,
            created_unix_s=time.time(),
            metadata={
                **metadata,  # the station's own keys win: provenance cannot be overridden
                "station": self.config.station_id,
                "adapter": spec.name,
                "policy": self.broker.spec.name,
                "training_target": self.config.arbitration.training_target.value,
                ARBITRATION: arbitration_metadata(self.config.arbitration),
                **camera_metadata,
            },  # the loop adds "checkpoint_id": the one of the episode's first chunk
            camera_keys=tuple(camera_shapes),
        )
        try:
            validate_header(header)
        except EpisodeFormatError as exc:
            raise StationInputError(f"cannot record this episode: {exc}") from exc
        if self.recorder.path_for(episode_id).exists():
            # A conflict with what is recorded (409), not a malformed value: the id itself is fine.
            raise StationError(f"episode {episode_id!r} already exists; episode ids must be unique")
        health = self.recorder.health()
        if not health.ok:
            raise RecorderUnavailable(f"the recorder cannot record: {'; '.join(health.reasons)}")
        self._call(lambda loop: loop.begin_episode(header, seed))
        self.recorder.sync(self.command_timeout_s)
        failure = self.recorder.episode_failure(episode_id)
        if failure is not None:
            self._call(lambda loop: loop.end_failed_episode(episode_id))
            raise RecorderUnavailable(f"could not record episode {episode_id!r}: {failure}")

    def stop_episode(self, reason: str = "stopped") -> EpisodeSummary:
        """End the episode; returns once its file is closed (or its recording failed).

        ``n_ticks`` of the summary are the ticks on disk; ``failed`` says the recorder failed.
        """
        try:
            validate_reason(reason)
        except EpisodeFormatError as exc:
            raise StationInputError(str(exc)) from exc
        result = self._call(lambda loop: loop.end_episode(reason))
        assert isinstance(result, EpisodeSummary)
        self.recorder.sync(self.command_timeout_s)
        outcome = self.recorder.outcome(result.episode_id)
        if outcome is None:  # still being written (a full disk): the recorder reports it later
            return result
        kind, n_ticks = outcome
        if kind != "failed":
            return replace(result, n_ticks=n_ticks)
        why = self.recorder.episode_failure(result.episode_id) or "recorder failed"
        return replace(result, n_ticks=n_ticks, failed=True, reason=why[:MAX_REASON_CHARS])

    def discard_episode(self) -> None:
        """Stop the episode with footer reason "discarded"; the file is kept (data is never deleted)."""
        self.stop_episode(reason="discarded")

    def run_episode(
        self,
        *,
        episode_id: str,
        task: str,
        seed: int | None,
        source: EpisodeSource,
        metadata: dict[str, Any],
        max_ticks: int,
        stop_on_success: bool = True,
        before_tick: Callable[[TickRecord | None], None] | None = None,
    ) -> EpisodeSummary:
        """Non-real-time: run a whole episode on this thread, as fast as possible.

        ``before_tick(last_tick)`` runs before every tick on this (the loop's) thread, with the
        previous tick's record (``None`` before the first): a simulated operator or clock hooks in here.
        """
        if self._thread is not None:
            raise StationError(
                "run_episode needs LoopConfig(realtime=False); this station ticks in real time"
            )
        if not self._started:
            raise StationError("call start() first")
        self.start_episode(episode_id=episode_id, task=task, seed=seed, source=source, metadata=metadata)
        last_tick: TickRecord | None = None
        for _ in range(max_ticks):
            if self.loop.episode is None:  # ended by a fault or an emergency stop
                break
            if before_tick is not None:
                before_tick(last_tick)
            last_tick = self.loop.tick()
            if stop_on_success and self.loop.episode is not None and self.adapter.progress().success:
                return self.stop_episode("success")
        if self.loop.episode is None:
            why = self.loop.fault or self.recorder.episode_failure(episode_id) or "stopped"
            raise StationError(f"episode {episode_id!r} ended early: {why}")
        return self.stop_episode("timeout")

    def add_episode_listener(self, callback: EpisodeListener) -> None:
        """``callback(EpisodeEvent)`` on started/stopped/interrupted, from the recorder thread."""
        self.recorder.add_listener(callback)

    def sync_recorder(self, timeout_s: float = 10.0) -> bool:
        return self.recorder.sync(timeout_s)

    # ---------------------------------------------------------------- modes, safety, policy

    def set_mode(self, name: str) -> None:
        mode_from_name(name)  # a clear error with the valid names, before touching the loop
        self._call(lambda loop: loop.set_mode(name))

    def set_training_target(self, target: str) -> None:
        """``blended`` (default) or ``human`` (the paper's "human action targets" ablation)."""
        try:
            value = TrainingTarget(target)
        except ValueError:
            valid = ", ".join(t.value for t in TrainingTarget)
            raise StationError(f"unknown training target {target!r}; valid: {valid}") from None
        self._call(lambda loop: loop.set_training_target(value))
        self.config = replace(
            self.config, arbitration=replace(self.config.arbitration, training_target=value)
        )

    def emergency_stop(self) -> None:
        """Stop the robot now. The lease is revoked; the running episode ends ("emergency_stop")."""
        self.sessions.revoke()
        future = self._post(lambda loop: loop.emergency_stop())
        try:
            future.result(timeout=max(0.5, 4 * self.config.loop.period_s))
        except FutureTimeout:
            log.error("control loop did not answer the emergency stop in time; stopping the adapter directly")
            self.adapter.emergency_stop()

    def clear_emergency_stop(self) -> None:
        self._call(lambda loop: loop.clear_emergency_stop())

    def swap_policy(self, policy: Policy) -> None:
        """Replace the policy between episodes (the old one is closed)."""

        def swap(loop: ControlLoop) -> None:
            if loop.episode is not None:
                raise ControlLoopError("cannot swap the policy during an episode; stop it first")
            old = loop.broker
            new = ChunkBroker(policy, self.config.broker, self.config.loop.period_s, self._clock)
            new.start()
            loop.broker = new
            self.broker = new
            old.close()

        self._call(swap)

    # ---------------------------------------------------------------- operators and state

    def submit_operator_input(self, client_id: str, value: OperatorInput) -> InputOutcome:
        return self.sessions.submit(client_id, value, self._clock())

    def snapshot(self) -> StateSnapshot:
        with self._snapshot_cond:
            if self._snapshot is None:
                raise StationError("no snapshot yet: call start() first")
            return self._snapshot

    def wait_snapshot(self, after_seq: int, timeout_s: float) -> tuple[int, StateSnapshot | None]:
        """Block until a snapshot newer than ``after_seq`` (for threads; never the event loop)."""
        with self._snapshot_cond:
            self._snapshot_cond.wait_for(lambda: self._snapshot_seq > after_seq, timeout=timeout_s)
            return self._snapshot_seq, self._snapshot

    @property
    def snapshot_seq(self) -> int:
        return self._snapshot_seq

    @property
    def loop_alive(self) -> bool:
        """The loop thread is ticking (a non-real-time station counts as alive once started)."""
        if self._thread is not None:
            return self._thread.is_alive()
        return self._started and not self.config.loop.realtime

    def health(self) -> HealthReport:
        """Loop, policy worker and recorder health (see ``server.station.health``)."""
        snapshot = self.snapshot()
        return assess(
            loop_alive=self.loop_alive,
            snapshot=snapshot,
            snapshot_age_s=time.time() - snapshot.server_time_ms / 1000.0,
            worker_error=self.broker.last_error,
            recorder=self.recorder.health(),
        )

    @property
    def episode_running(self) -> bool:
        return self.loop.episode is not None

    # ---------------------------------------------------------------- internals

    def _start_cameras(self, cameras: CameraHub) -> None:
        shared = sorted(set(self.adapter.spec.observation_shapes) & set(cameras.observation_shapes))
        if shared:
            raise StationError(
                f"camera observation keys {', '.join(shared)} are also the adapter's observations; "
                "rename the cameras (or turn off the adapter's own camera rendering)"
            )
        try:
            cameras.start()
        except CameraHubError as exc:
            raise StationError(str(exc)) from exc

    def _publish(self, snapshot: StateSnapshot) -> None:
        with self._snapshot_cond:
            self._snapshot = snapshot
            self._snapshot_seq += 1
            self._snapshot_cond.notify_all()

    def _post(self, command: Callable[[ControlLoop], object]) -> Future[object]:
        future = self.loop.post(command)
        if self._thread is None:
            self.loop.run_commands()  # non-real-time: run on the caller's thread
        return future

    def _call(self, command: Callable[[ControlLoop], object]) -> object:
        if not self._started:
            raise StationError("the station is not started; call start() first")
        try:
            return self._post(command).result(timeout=self.command_timeout_s)
        except (ControlLoopError, AdapterError) as exc:
            raise StationError(str(exc)) from exc
        except FutureTimeout as exc:
            raise StationError(f"the control loop did not answer within {self.command_timeout_s} s") from exc
