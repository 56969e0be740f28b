"""What the control loop publishes each tick (a ``StateSnapshot``), and its thread priority.

Pure construction from the loop's state: no adapter calls, no clock except the wall time stamp
the page uses to estimate its clock offset.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from server.core.arbitration import DofGroups
from server.core.episode_format import TickRecord
from server.core.protocol import StateSnapshot

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SnapshotContext:
    """The loop state a snapshot reports besides the tick's record."""

    tick: int
    now_s: float
    mode: str
    episode_state: str  # running | estopped | idle
    groups: DofGroups
    ee_position: Any  # the observation's end-effector position (3,), or None
    planned: FloatArray | None  # the policy's remaining chunk (k, action_dim), normalised
    planned_points: int  # at most this many points of the planned path
    step_m: float  # metres per tick at a normalised translation of 1.0
    alpha: FloatArray  # the arbitration state's alpha (used when no record)
    controller: str
    last_input_seq: int
    overruns: int
    episode_id: str
    episode_tick: int
    recorder_error: str = ""  # the recorder's banner: why recording fails or failed
    camera_error: str = ""  # why cameras are stale or failed (a banner; the robot holds in an episode)
    stale_cameras: tuple[str, ...] = ()
    policy_warning: str = ""  # ``Policy.warning()``: e.g. a confidence fixed at 1


def planned_path(
    ee: FloatArray, planned: FloatArray | None, step_m: float, points: int
) -> tuple[tuple[float, ...], ...]:
    """The planned chunk's translations integrated from the end effector: (k, 3) metres."""
    if planned is None or not planned.shape[0] or ee.shape != (3,):
        return ()
    k = min(planned.shape[0], points)
    path = ee + np.cumsum(planned[:k, :3] * step_m, axis=0)
    return tuple(tuple(float(v) for v in p) for p in path)


def _floats(values: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


def build_snapshot(
    context: SnapshotContext,
    record: TickRecord | None,
    hold_reason: str,
    deadman: bool = False,
    policy_latency_s: float = 0.0,
) -> StateSnapshot:
    """The snapshot of one tick; outside an episode (``record`` None) the neutral values."""
    n = context.groups.count
    raw_ee = context.ee_position if context.ee_position is not None else np.zeros(0)
    ee = np.asarray(raw_ee, dtype=np.float64).reshape(-1)
    return StateSnapshot(
        tick=context.tick,
        time_s=context.now_s,
        mode=context.mode,
        episode_state=context.episode_state,
        group_names=context.groups.names,
        alpha=_floats(record.alpha if record is not None else context.alpha),
        alpha_target=_floats(record.alpha_target) if record is not None else (1.0,) * n,
        similarity=_floats(record.similarity) if record is not None else (1.0,) * n,
        magnitude=_floats(record.magnitude) if record is not None else (0.0,) * n,
        intervening=tuple(bool(a) for a in record.intervening) if record is not None else (False,) * n,
        confidence=float(record.confidence) if record is not None else 0.0,
        holding=record.holding if record is not None else True,
        hold_reason=hold_reason,
        controller=context.controller,
        you_control=False,
        last_input_seq=context.last_input_seq,
        ee_position=_floats(ee) if ee.shape == (3,) else (),
        human_command=_floats(record.human_action) if record is not None else (),
        executed_command=_floats(record.executed_action) if record is not None else (),
        planned_path=planned_path(ee, context.planned, context.step_m, context.planned_points),
        latencies_ms={
            "policy": policy_latency_s * 1000.0,
            "lateness": (record.lateness_s * 1000.0) if record is not None else 0.0,
        },
        overruns=context.overruns,
        server_time_ms=time.time() * 1000.0,
        deadman_tripped=deadman,
        episode_id=context.episode_id,
        episode_tick=context.episode_tick,
        recorder_error=context.recorder_error[:500],
        camera_error=context.camera_error[:500],
        stale_cameras=context.stale_cameras,
        policy_warning=context.policy_warning[:500],
    )


def raise_thread_priority(priority: int) -> None:
    """SCHED_FIFO for the calling thread (Linux); a refusal is logged, never fatal."""
    setter = getattr(os, "sched_setscheduler", None)
    if setter is None:
        log.warning("real-time priority is not supported on this platform")
        return
    try:
        setter(0, os.SCHED_FIFO, os.sched_param(priority))  # 0: the calling thread
    except (PermissionError, OSError) as exc:
        log.warning("cannot raise the control loop to SCHED_FIFO %d: %s", priority, exc)
