"""The policy interface the server sees, whatever sits behind it.

Implemented by the remote worker client (``policy_worker.client``), an in-process model, a
scripted expert, chunk brokers and test fakes. Torch-free, like everything the server imports.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[Any]
Observation = Mapping[str, Array]  # one observation: key -> array of the key's shape


@dataclass(frozen=True)
class PolicySpec:
    """What a policy consumes and produces."""

    action_dim: int
    horizon: int  # T_p: actions per chunk
    n_action_steps: int  # T_a: actions executed before replanning
    obs_history: int  # T_o: observations per request, oldest first
    observation_shapes: dict[str, tuple[int, ...]]
    name: str = "policy"
    checkpoint_id: str = ""


@dataclass(frozen=True)
class ActionChunk:
    """A chunk of normalised actions and the confidence of the observation it answered."""

    actions: npt.NDArray[np.float64]  # (horizon, action_dim), each axis in [-1, 1]
    confidence: float  # C = 1 - u_hat in [0, 1]
    timings_ms: dict[str, float] = field(default_factory=dict)
    checkpoint_id: str = ""
    knn_distance: float | None = None  # raw k-th-neighbour distance behind ``confidence`` (None: unknown)
    knn_bounds: tuple[float, float] | None = None  # (lo, hi) it was normalised with


class Policy(abc.ABC):
    """``infer(history) -> chunk``; ``confidence(observation)``; ``reset()``."""

    @property
    @abc.abstractmethod
    def spec(self) -> PolicySpec: ...

    @abc.abstractmethod
    def infer(self, history: list[Observation]) -> ActionChunk:
        """Return a chunk for ``history`` (``spec.obs_history`` observations, oldest first)."""

    @abc.abstractmethod
    def confidence(self, observation: Observation) -> float:
        """C = 1 - u_hat for one observation, cheaper than ``infer``."""

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget any per-episode state."""

    def check_alive(self) -> None:  # noqa: B027 - optional hook
        """Raise if the policy could not answer now (its worker is down); cheap, no inference.
        An in-process policy has nothing to check."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release connections or models."""

    def warning(self) -> str:
        """A standing caveat the station shows beside the policy ("" for none), e.g. a confidence
        fixed at 1 (``policy_worker.openpi_policy``). Cheap, no I/O: asked for every snapshot."""
        return ""
