"""The scripted policy of a real arm before any policy is trained: hold still.

A station needs a policy action every tick (a tick without one holds the robot), so a first
teleoperation session on a real arm (``mode = "teleop"``, ``policy = "scripted"``) runs on
this: zero twist, the gripper where the observation says it is, confidence 0 (it never claims
authority). In ``teleop`` mode the operator's command passes through unchanged.
"""

from __future__ import annotations

import numpy as np

from server.core.policy import ActionChunk, Observation, Policy, PolicySpec

GRIPPER_KEY = "robot0_gripper_qpos"
HORIZON = 32  # actions per chunk: a constant chunk may be long, so that one covers the ticks
N_ACTION_STEPS = 16  # until the next reply arrives (a one-action chunk would always come late)


class HoldStillPolicy(Policy):
    """Constant chunks: no motion, the gripper as observed (-1 open .. +1 closed)."""

    def __init__(self, observation_shapes: dict[str, tuple[int, ...]], finger_open_m: float) -> None:
        if not finger_open_m > 0:
            raise ValueError(f"finger_open_m must be positive, got {finger_open_m}")
        self._spec = PolicySpec(7, HORIZON, N_ACTION_STEPS, 1, dict(observation_shapes), name="hold_still")
        self.finger_open_m = finger_open_m

    @property
    def spec(self) -> PolicySpec:
        return self._spec

    def infer(self, history: list[Observation]) -> ActionChunk:
        actions = np.zeros((HORIZON, 7))  # (horizon, action_dim)
        if history and GRIPPER_KEY in history[-1]:
            finger_m = float(np.asarray(history[-1][GRIPPER_KEY])[0])  # one finger's opening
            actions[:, 6] = float(np.clip(1.0 - 2.0 * finger_m / self.finger_open_m, -1.0, 1.0))
        else:
            actions[:, 6] = -1.0
        return ActionChunk(actions, confidence=0.0, checkpoint_id="hold-still")

    def confidence(self, observation: Observation) -> float:
        return 0.0
