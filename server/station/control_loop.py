"""The control loop: one tick = observe, policy action, operator input, arbitrate, command, record.

It owns the robot adapter: nothing else calls the adapter while the loop runs. Other threads
talk to it only through :meth:`ControlLoop.post` (commands executed at the top of the next
tick), the operator mailbox (:class:`~server.station.operator_session.OperatorSessions`) and the
published snapshot. Real time: deadlines from a monotonic clock, sleep to ``spin_s`` before the
deadline and spin the rest, lateness and overruns counted and recorded. ``LoopConfig.realtime
= False`` runs the same :meth:`tick` back to back (simulation experiments, deterministic tests).

A tick without a policy action (no chunk covers it, the worker is slow or gone) holds the robot:
``adapter.hold()``, the arbitration state is frozen, the tick is recorded with
``policy_available=False, holding=True``. Cameras (a :class:`~server.station.camera_hub.CameraHub`)
add their newest frames to each observation as ``<name>_image``; a tick where one is stale
(too old, failed) holds the same way without asking the policy, whose history and chunks are
dropped when the cameras go stale (``broker.reset``): once the frames are fresh again the
policy starts over from them (``server.station.loop_cameras``). The snapshot names the stale
cameras. Whatever ends the loop, a ``finally`` holds the robot.
An episode whose recording fails ends at the next tick (footer reason ``recorder_failed``), and
none starts while the recorder is unhealthy. Provenance: the header's ``checkpoint_id`` is the
one of the episode's first chunk (requested after the reset), the footer's ``checkpoint_ids``
every checkpoint whose actions the episode executed.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from robot_adapters.base import AdapterError, RobotAdapter, with_simulator
from server.core.arbitration import ArbitrationState, TrainingTarget, arbitrate, mode_from_name
from server.core.episode_format import EpisodeFooter, EpisodeHeader, TickRecord
from server.core.protocol import StateSnapshot
from server.station.camera_hub import CameraHub
from server.station.chunk_broker import ChunkBroker, PolicyStep
from server.station.loop_cameras import LoopCameras
from server.station.loop_commands import CommandQueue
from server.station.loop_snapshot import SnapshotContext, build_snapshot, raise_thread_priority
from server.station.loop_types import EpisodeRun, EpisodeSummary, TickObserver, TickStats
from server.station.operator_session import OperatorSessions
from server.station.recorder import Recorder
from server.station.settings import StationConfig
from server.station.thread_usage import thread_usage
from server.station.tick_record import human_action, tick_record
from server.station.tick_schedule import TickSchedule

log = logging.getLogger(__name__)


class ControlLoopError(RuntimeError):
    """Base of control-loop errors."""


# A loop command runs on the loop thread; its result completes the caller's future.
LoopCommand = Callable[["ControlLoop"], object]


class ControlLoop:
    """The 30 Hz loop. ``run`` on a dedicated thread, or ``tick`` by hand (non-real-time)."""

    def __init__(
        self,
        adapter: RobotAdapter,
        broker: ChunkBroker,
        sessions: OperatorSessions,
        recorder: Recorder,
        config: StationConfig,
        publish: Callable[[StateSnapshot], None],
        observer: TickObserver | None = None,
        clock: Callable[[], float] = time.monotonic,
        cameras: CameraHub | None = None,
    ) -> None:
        self.adapter = adapter
        self.cameras = LoopCameras(cameras)
        self.broker = broker
        self.sessions = sessions
        self.recorder = recorder
        self.config = config
        self._publish = publish
        self.observer = observer
        self._clock = clock
        self._commands: CommandQueue[ControlLoop] = CommandQueue()
        self.mode = mode_from_name(config.mode)
        groups = config.arbitration.groups
        self._state = ArbitrationState.initial(groups)
        self.episode: EpisodeRun | None = None
        self.estopped = False
        self.fault = ""
        self.global_tick = 0
        self.n_overruns = 0
        self._reanchor = True
        self._last_start_s: float | None = None
        self._last_seq_applied = -1
        self._last_gripper = -1.0
        self._observation: dict[str, Any] = {}
        self._primed_observation = False
        self._replies_seen = 0
        self._step_m: float | None = None  # metres per tick at 1.0, known once connected

    @property
    def latest_observation(self) -> Mapping[str, Any]:
        """The last observation read (any thread: the loop replaces the dict, never mutates it)."""
        return self._observation

    # ---------------------------------------------------------------- commands

    def post(self, command: LoopCommand) -> Future[object]:
        """Queue ``command`` for the loop thread; the future holds its result or exception."""
        return self._commands.post(command)

    def run_commands(self) -> None:
        """Run the posted commands (the loop thread, or the caller's when not real-time)."""
        self._commands.run(self)

    # ---------------------------------------------------------------- episodes (loop thread)

    def begin_episode(self, header: EpisodeHeader, seed: int | None) -> Path:
        if self.episode is not None:
            raise ControlLoopError(f"episode {self.episode.header.episode_id!r} is running; stop it first")
        if self.estopped:
            raise ControlLoopError("emergency stop is active; clear it before starting an episode")
        recorder = self.recorder.health()
        if not recorder.ok:
            raise ControlLoopError(f"the recorder cannot record: {'; '.join(recorder.reasons)}")
        if stale := self.cameras.start_refusal():
            raise ControlLoopError(f"cannot start an episode while {stale}")
        observation = self.cameras.prime(self.adapter.reset(seed))
        self.fault = ""  # the reset recovered the robot
        self._observation = observation
        self.broker.reset()
        primed = self.broker.prime(self.global_tick, observation)
        checkpoint_id = self.broker.checkpoint_id if primed else ""  # the chunk the episode starts with
        header = replace(header, metadata={**header.metadata, "checkpoint_id": checkpoint_id})
        if (simulator := self.adapter.simulator_model()) is not None:  # robomimic's states, model_file
            header = with_simulator(header, simulator)
        path = self.recorder.open(header)
        self.episode = EpisodeRun(header, path)
        if not primed:
            self.episode.hold_reasons.add("no first chunk")
        self._state = ArbitrationState.initial(self.config.arbitration.groups)
        self._last_seq_applied = -1
        self._reanchor = True  # reset and priming took time: restart the schedule
        self._primed_observation = True
        return path

    def end_episode(self, reason: str, kind: str = "stopped") -> EpisodeSummary:
        run = self.episode
        if run is None:
            raise ControlLoopError("no episode is running")
        self.episode = None
        success: bool | None = None
        highest: int | None = None
        try:
            progress = self.adapter.progress()
            success, highest = progress.success, progress.highest_subtask
        except AdapterError as exc:
            log.warning("progress() failed at episode end: %s", exc)
        metadata = run.footer_metadata(cameras=self.cameras.hub is not None)
        footer = EpisodeFooter(run.n_ticks, time.time(), reason, success, highest, metadata)
        self.recorder.finish(footer, kind, run.header.episode_id)
        self._safe_hold()
        return run.summary(reason, kind, success, highest)

    def end_failed_episode(self, episode_id: str) -> None:
        """End ``episode_id`` if it is running and the recorder failed it (else nothing)."""
        run = self.episode
        mine = run is not None and run.header.episode_id == episode_id
        if mine and self.recorder.episode_failure(episode_id) is not None:
            self.end_episode("recorder_failed", kind="failed")

    def set_mode(self, name: str) -> None:
        if self.episode is not None:
            raise ControlLoopError("cannot switch the arbitration mode during an episode; stop it first")
        self.mode = mode_from_name(name)
        self._state = ArbitrationState.initial(self.config.arbitration.groups)

    def set_training_target(self, target: TrainingTarget) -> None:
        """Record the blended (default) or the human's action as the training target."""
        if self.episode is not None:
            raise ControlLoopError("cannot switch the training target during an episode; stop it first")
        arbitration = replace(self.config.arbitration, training_target=target)
        self.config = replace(self.config, arbitration=arbitration)

    def emergency_stop(self) -> None:
        self.estopped = True
        try:
            self.adapter.emergency_stop()
        finally:
            if self.episode is not None:
                self.end_episode("emergency_stop")

    def clear_emergency_stop(self) -> None:
        self.estopped = False
        self.fault = ""

    # ---------------------------------------------------------------- running

    def run(self, stop: threading.Event) -> None:
        """Tick until ``stop`` is set; the robot is held however this returns."""
        if self.config.loop.realtime_priority is not None:
            raise_thread_priority(self.config.loop.realtime_priority)
        schedule = TickSchedule(self.config.loop, self._clock)
        try:
            while not stop.is_set():
                if self._reanchor:
                    schedule.reanchor()
                    self._reanchor = False
                self.tick(*schedule.wait())
                schedule.advance()
        finally:
            self._safe_hold()
            if self.episode is not None:
                self.end_episode("interrupted", kind="interrupted")

    def tick(self, now_s: float | None = None, lateness_s: float = 0.0, missed: int = 0) -> TickRecord | None:
        """One tick. Returns the recorded tick, or ``None`` outside an episode."""
        start_s = self._clock() if now_s is None else now_s
        usage_at_start = thread_usage()
        self.run_commands()
        overrun = lateness_s > self.config.loop.overrun_s or missed > 0
        self.n_overruns += missed + (1 if overrun and missed == 0 else 0)
        record: TickRecord | None = None
        input_latency: float | None = None
        policy_ok = False
        if self.episode is not None:  # the recorder closed a failed episode's file already
            self.end_failed_episode(self.episode.header.episode_id)
        try:
            if self.episode is None or self.estopped or self.fault:
                self._idle_tick(start_s)
            else:
                record, input_latency = self._episode_tick(start_s, lateness_s, overrun)
                policy_ok = record.policy_available
        except Exception as exc:  # fail closed: hold, end the episode, stay up and report
            kind = "adapter fault" if isinstance(exc, AdapterError) else "internal error"
            self.fault = f"{kind}: {type(exc).__name__}: {exc}"
            log.exception("control loop: %s", self.fault)
            self._safe_hold()
            if self.episode is not None:
                self.end_episode("adapter_fault" if isinstance(exc, AdapterError) else "internal_error")
            self._publish_snapshot(start_s, None, None, hold_reason=self.fault)
        self.global_tick += 1
        if self.observer is not None:
            interval = start_s - self._last_start_s if self._last_start_s is not None else 0.0
            reply_latency: float | None = None
            if self.broker.n_replies != self._replies_seen:
                self._replies_seen = self.broker.n_replies
                reply_latency = self.broker.last_reply_latency_s
            self.observer.on_tick(
                TickStats(
                    lateness_s,
                    interval,
                    self._clock() - start_s,
                    overrun,
                    missed,
                    record is not None,
                    policy_ok,
                    reply_latency,
                    input_latency,
                    thread_usage() - usage_at_start,
                    *self.cameras.stats(),
                )
            )
        self._last_start_s = start_s
        return record

    def _idle_tick(self, now_s: float) -> None:
        self.cameras.idle()
        if not self.fault:  # a faulted robot is not polled; reset() in the next episode recovers
            self._observation = self.adapter.observe()
        self._safe_hold()
        if self.estopped:
            reason = "emergency stop"
        elif self.fault:
            reason = self.fault
        else:
            reason = "no episode running"
        self._publish_snapshot(now_s, None, None, hold_reason=reason)

    def _episode_tick(
        self, now_s: float, lateness_s: float, overrun: bool
    ) -> tuple[TickRecord, float | None]:
        run = self.episode
        assert run is not None
        primed = self._primed_observation
        self._primed_observation = False
        # the reset observation the first chunk answered, or this tick's; with the cameras' frames
        observation = self.cameras.observe(self._observation if primed else self.adapter.observe(), primed)
        sim_state = self.adapter.simulator_state() if run.header.sim_state_dim else None  # before it moves
        if self.cameras.stale:
            step = self._camera_hold(run)
        else:
            self.cameras.fresh()
            step = self.broker.step(self.global_tick, observation, already_pushed=primed)
        self._observation = observation
        view = self.sessions.latest_input(now_s)
        human, gripper_active = human_action(view, self.config.arbitration.groups.action_dim)
        input_latency: float | None = None
        if step.action is None:
            self._safe_hold()
            if not self.cameras.stale:
                run.n_unavailable += 1
                run.hold_reasons.add(":".join(step.hold_reason.split(":")[:2])[:80])
            executed = np.zeros_like(human)
            executed[6] = self._last_gripper
            result = None
        else:
            result = arbitrate(
                human if view.value is not None else None,
                step.action,
                step.confidence,
                self._state,
                self.mode,
                self.config.arbitration,
                human_gripper_active=gripper_active,
            )
            sent = self.adapter.command(result.blended)
            if view.value is not None and view.value.seq != self._last_seq_applied:
                self._last_seq_applied = view.value.seq
                received = now_s - view.age_s
                input_latency = self._clock() - received
            self._state = result.state
            if step.checkpoint_id not in run.checkpoint_ids:
                run.checkpoint_ids.append(step.checkpoint_id)
            executed = np.asarray(sent.action, dtype=np.float64)
            self._last_gripper = float(executed[6])
        if overrun:
            run.n_overruns += 1
        record = tick_record(
            run.n_ticks,
            now_s,
            observation,
            human,
            view.value is not None,
            step,
            result,
            executed,
            self._state.alpha,
            overrun,
            lateness_s,
            self.cameras.record_fields(),
            sim_state,
        )
        self.recorder.append(record)
        run.n_ticks += 1
        hold_reason = step.hold_reason
        if view.deadman_tripped and not hold_reason:
            hold_reason = (
                f"deadman: no operator input for {view.age_s * 1000:.0f} ms; control returned to the policy"
            )
            if view.late_by_client_clock:
                hold_reason = (
                    f"deadman: operator input {view.age_s * 1000:.0f} ms old by the page's clock (slow "
                    "computer or link); control returned to the policy"
                )
        self._publish_snapshot(now_s, record, step.planned, hold_reason, view.deadman_tripped, step.latency_s)
        limit = self.config.max_episode_ticks
        if limit is not None and run.n_ticks >= limit:
            self.end_episode("timeout")
        return record, input_latency

    def _camera_hold(self, run: EpisodeRun) -> PolicyStep:
        """A held tick for stale cameras; on the first one the policy's history and chunks go."""
        reason, stale = self.cameras.banner()
        if self.cameras.went_stale():
            log.warning("holding the robot: %s", reason)
            self.broker.reset()  # its history holds the stale frames: start over once they are fresh
        run.n_camera_stale += 1
        run.hold_reasons.update(f"camera stale: {name}" for name in stale)
        planned = np.zeros((0, self.config.arbitration.groups.action_dim))
        return PolicyStep(None, 0.0, reason, planned, self.broker.latency_s, "")

    def _safe_hold(self) -> None:
        try:
            self.adapter.hold()
        except Exception as exc:  # nothing more we can do from here; report it
            log.error("adapter.hold() failed: %s", exc)

    def _publish_snapshot(
        self,
        now_s: float,
        record: TickRecord | None,
        planned: npt.NDArray[np.float64] | None,
        hold_reason: str,
        deadman: bool = False,
        policy_latency_s: float = 0.0,
    ) -> None:
        if self.global_tick % self.config.loop.snapshot_every_ticks:
            return
        spec = self.adapter.spec
        if self._step_m is None:
            self._step_m = spec.scaling.max_linear_m_s / spec.scaling.control_rate_hz
        run = self.episode
        camera_error, stale_cameras = self.cameras.banner()
        self._publish(
            build_snapshot(
                SnapshotContext(
                    tick=self.global_tick,
                    now_s=now_s,
                    mode=self.mode.name,
                    episode_state="running" if run is not None else ("estopped" if self.estopped else "idle"),
                    groups=self.config.arbitration.groups,
                    ee_position=self._observation.get(spec.ee_position_key),
                    planned=planned,
                    planned_points=self.config.planned_path_points,
                    step_m=self._step_m,
                    alpha=self._state.alpha,
                    controller=self.sessions.controller_label(),
                    last_input_seq=self._last_seq_applied,
                    overruns=self.n_overruns,
                    episode_id=run.header.episode_id if run is not None else "",
                    episode_tick=run.n_ticks if run is not None else 0,
                    recorder_error=self.recorder.health().banner,
                    camera_error=camera_error,
                    stale_cameras=stale_cameras,
                    policy_warning=self.broker.warning(),
                ),
                record,
                hold_reason,
                deadman,
                policy_latency_s,
            )
        )
