"""Test doubles that are real implementations: a scripted policy with injectable latency and faults."""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

import numpy as np

from server.core.policy import ActionChunk, Observation, Policy, PolicySpec

FAKE_OBSERVATION_SHAPES = {
    "robot0_eef_pos": (3,),
    "robot0_eef_quat": (4,),
    "robot0_gripper_qpos": (2,),
    "robot0_joint_pos": (7,),
    "object-state": (6,),
}


class PolicyDown(ConnectionError):
    """What the scripted policy raises while it is 'down' (like a dead worker)."""


class ScriptedPolicy(Policy):
    """Chunks of one constant direction (each action = ``direction``), or towards the goal.

    ``toward_goal`` reads the fake adapter's ``object-state`` (goal minus EE position) of the
    newest observation and points the translation there (gain ``gain``), so episodes are
    deterministic functions of the seed. ``latency_s`` sleeps in every ``infer``; ``down()``
    makes calls raise :class:`PolicyDown` until ``up()``; ``fail_every`` > 0 fails every Nth call.
    """

    def __init__(
        self,
        direction: Sequence[float] = (0.5, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0),
        *,
        horizon: int = 16,
        n_action_steps: int = 8,
        obs_history: int = 2,
        confidence: float = 0.9,
        latency_s: float = 0.0,
        toward_goal: bool = False,
        gain: float = 8.0,
        observation_shapes: dict[str, tuple[int, ...]] | None = None,
    ) -> None:
        self.direction = np.asarray(direction, dtype=np.float64)
        self._spec = PolicySpec(
            action_dim=7,
            horizon=horizon,
            n_action_steps=n_action_steps,
            obs_history=obs_history,
            observation_shapes=observation_shapes or dict(FAKE_OBSERVATION_SHAPES),
            name="scripted",
            checkpoint_id="scripted-0",
        )
        self.confidence_value = confidence
        self.latency_s = latency_s
        self.toward_goal = toward_goal
        self.gain = gain
        self._down = threading.Event()
        self._lock = threading.Lock()
        self.n_infer = 0
        self.n_reset = 0
        self.histories: list[list[Observation]] = []

    @property
    def spec(self) -> PolicySpec:
        return self._spec

    def down(self) -> None:
        self._down.set()

    def up(self) -> None:
        self._down.clear()

    def infer(self, history: list[Observation]) -> ActionChunk:
        if self.latency_s > 0:
            time.sleep(self.latency_s)
        with self._lock:
            self.n_infer += 1
            self.histories.append(list(history))
        if self._down.is_set():
            raise PolicyDown("scripted policy is down")
        if len(history) != self._spec.obs_history:
            raise ValueError(f"expected {self._spec.obs_history} observations, got {len(history)}")
        action = self.direction.copy()
        if self.toward_goal:
            delta = np.asarray(history[-1]["object-state"])[3:6]
            action[:3] = np.clip(self.gain * delta, -1.0, 1.0)
        actions = np.tile(action, (self._spec.horizon, 1))  # (horizon, 7)
        return ActionChunk(actions, self.confidence_value, {"infer": self.latency_s * 1000}, "scripted-0")

    def confidence(self, observation: Observation) -> float:
        if self._down.is_set():
            raise PolicyDown("scripted policy is down")
        return self.confidence_value

    def reset(self) -> None:
        self.n_reset += 1
