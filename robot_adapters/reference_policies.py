"""Small policies for tests and experiments: a reach expert for the fake robot, a drifting one.

``FakeReachExpert`` is the scripted expert of :class:`~robot_adapters.fake.FakeAdapter`'s task
(reach the goal, close the gripper). ``DriftingPolicy`` is deliberately bad: it follows an
inner policy for ``good_steps`` ticks, then drifts in a fixed direction (with seeded noise),
so the simulated operator has something to correct.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from server.core.policy import ActionChunk, Observation, Policy, PolicySpec

Array = npt.NDArray[Any]


class FakeReachExpert(Policy):
    """P-controller to the fake task's goal, then close the gripper."""

    name = "fake_reach"

    def __init__(self, adapter: Any, gain_per_m: float = 10.0, close_within_m: float = 0.015) -> None:
        self.adapter = adapter
        self.gain_per_m = gain_per_m
        self.close_within_m = close_within_m

    @property
    def spec(self) -> PolicySpec:
        return PolicySpec(7, 1, 1, 1, dict(self.adapter.spec.observation_shapes), name="scripted_fake_reach")

    def act(self) -> Array:
        state = self.adapter.privileged_state()
        error = state["goal_pos"] - state["ee_pos"]
        action = np.zeros(7)
        action[:3] = np.clip(error * self.gain_per_m, -1.0, 1.0)
        action[6] = 1.0 if np.linalg.norm(error) < self.close_within_m else -1.0
        return action

    def infer(self, history: list[Observation]) -> ActionChunk:
        return ActionChunk(self.act()[None, :], confidence=1.0)

    def confidence(self, observation: Observation) -> float:
        return 1.0


class DriftingPolicy(Policy):
    """Good for ``good_steps`` ticks (the inner policy's action), then a constant drift."""

    def __init__(
        self,
        inner: Any,
        drift: tuple[float, ...] = (0.0, 0.8, 0.0, 0.0, 0.0, 0.0),
        good_steps: int = 10,
        noise_std: float = 0.05,
        confidence_value: float = 0.3,
        seed: int = 0,
    ) -> None:
        if len(drift) != 6:
            raise ValueError("drift needs 6 values (x, y, z, roll, pitch, yaw)")
        self.inner = inner
        self.drift = np.asarray(drift, dtype=np.float64)
        self.good_steps = good_steps
        self.noise_std = noise_std
        self.confidence_value = confidence_value
        self.seed = seed
        self.reset()

    @property
    def spec(self) -> PolicySpec:
        inner_spec: PolicySpec = self.inner.spec
        return PolicySpec(7, 1, 1, 1, dict(inner_spec.observation_shapes), name="drifting")

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self.steps = 0

    def act(self) -> Array:
        good = np.asarray(self.inner.act(), dtype=np.float64)
        self.steps += 1
        if self.steps <= self.good_steps:
            return good
        action = np.zeros(7)
        action[:6] = self.drift + self._rng.normal(0.0, self.noise_std, 6)
        action[6] = good[6]
        return np.clip(action, -1.0, 1.0)

    def infer(self, history: list[Observation]) -> ActionChunk:
        return ActionChunk(self.act()[None, :], confidence=self.confidence_value)

    def confidence(self, observation: Observation) -> float:
        return self.confidence_value
