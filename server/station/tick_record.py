"""What the control loop records of one episode tick: the operator's action and the ``TickRecord``.

Pure functions of what the tick saw and did; the loop calls them, they call nothing. A held tick
(no policy action) has no arbitration result: its similarity is 1, magnitude 0, nobody
intervenes and alpha stays where the frozen arbitration state left it.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from server.core.arbitration import ArbitrationResult
from server.core.episode_format import TickRecord
from server.station.chunk_broker import PolicyStep
from server.station.operator_session import InputView

FloatArray = npt.NDArray[np.float64]


def human_action(view: InputView, action_dim: int) -> tuple[FloatArray, bool]:
    """The operator's (action_dim,) action (zeros without input) and whether the gripper is held."""
    human = np.zeros(action_dim)
    gripper_active = False
    if view.value is not None:
        human[:6] = view.value.twist
        human[6] = view.value.gripper
        gripper_active = view.value.gripper_active
    return human, gripper_active


def tick_record(
    tick: int,
    now_s: float,
    observation: Mapping[str, Any],
    human: FloatArray,
    human_present: bool,
    step: PolicyStep,
    result: ArbitrationResult | None,
    executed: FloatArray,
    alpha: FloatArray,
    overrun: bool,
    lateness_s: float,
    frames: tuple[dict[str, int], dict[str, float]],
    sim_state: FloatArray | None = None,
) -> TickRecord:
    """The record of episode tick ``tick``; ``result`` None for a held tick, ``alpha`` (G,) the state's;
    ``sim_state`` the simulator's state when ``observation`` was read (simulators only)."""
    frame_index, frame_ages = frames
    n_groups = alpha.shape[0]
    blended, target = (executed, executed) if result is None else (result.blended, result.training_target)
    return TickRecord(
        tick=tick,
        t_monotonic_s=now_s,
        t_wall_s=time.time(),
        # camera frames are read-only and shared; the recorder encodes them on its thread
        observation={k: v if k in frame_ages else np.array(v, copy=True) for k, v in observation.items()},
        human_action=human,
        human_present=human_present,
        policy_action=step.action.copy() if step.action is not None else np.zeros_like(human),
        policy_available=step.action is not None,
        blended_action=np.asarray(blended, dtype=np.float64),
        executed_action=executed,
        training_target=np.asarray(target, dtype=np.float64),
        similarity=result.similarity if result is not None else np.ones(n_groups),
        magnitude=result.magnitude if result is not None else np.zeros(n_groups),
        alpha_target=result.alpha_target if result is not None else alpha.copy(),
        alpha=result.alpha if result is not None else alpha.copy(),
        intervening=result.intervening if result is not None else np.zeros(n_groups, dtype=bool),
        confidence=step.confidence,
        holding=step.action is None,
        overrun=overrun,
        lateness_s=max(0.0, lateness_s),
        image_frame_index=frame_index,
        image_age_s=frame_ages,
        knn_distance=step.knn_distance,
        knn_bounds=step.knn_bounds,
        sim_state=sim_state,
    )
