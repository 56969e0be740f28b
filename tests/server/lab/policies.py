"""A real, tiny policy for rollout tests: drive to the goal seen in ``object-state``, then close."""

from __future__ import annotations

import numpy as np

from server.core.policy import ActionChunk, Observation, Policy, PolicySpec

SHAPES: dict[str, tuple[int, ...]] = {
    "robot0_eef_pos": (3,),
    "robot0_eef_quat": (4,),
    "robot0_gripper_qpos": (2,),
    "robot0_joint_pos": (7,),
    "object-state": (6,),
}


class ReachPolicy(Policy):
    """``object-state`` = (goal, goal - ee): a proportional controller toward the goal."""

    def __init__(self, gain: float = 20.0, horizon: int = 8, n_action_steps: int = 4) -> None:
        self.gain = gain
        self._spec = PolicySpec(7, horizon, n_action_steps, 2, SHAPES, name="reach")
        self.calls = 0

    @property
    def spec(self) -> PolicySpec:
        return self._spec

    def infer(self, history: list[Observation]) -> ActionChunk:
        self.calls += 1
        delta = np.asarray(history[-1]["object-state"])[3:]  # (3,) metres to the goal
        action = np.zeros(7)
        action[:3] = np.clip(self.gain * delta, -1, 1)
        action[6] = 1.0 if np.linalg.norm(delta) < 0.01 else -1.0
        return ActionChunk(np.tile(action, (self._spec.horizon, 1)), confidence=1.0)

    def confidence(self, observation: Observation) -> float:
        return 1.0
