"""The robot adapter interface: one small base class for the robot role.

A command is a normalised delta action ``[x, y, z, roll, pitch, yaw, gripper]`` with each
entry in [-1, 1]: translation as a velocity fraction of ``ActionScaling.max_linear_m_s``,
rotation as an axis-angle rate fraction of ``max_angular_rad_s``, gripper -1 open / +1 closed.
Constructors only store configuration; I/O starts in ``connect()``. ``command`` returns what
was actually sent after the safety clamp (LeRobot's ``send_action`` contract).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, replace
from types import TracebackType
from typing import Any, Self

import numpy as np
import numpy.typing as npt

from server.core.episode_format import EpisodeHeader
from server.core.episode_metadata import SIM_ENV

Array = npt.NDArray[Any]
ACTION_DIM = 7


class AdapterError(RuntimeError):
    """Base of adapter errors."""


class AdapterFault(AdapterError):
    """The robot reported a fault or lost connection; the adapter holds the robot."""


class NotConnected(AdapterError):
    """A call that needs ``connect()`` first."""


@dataclass(frozen=True)
class ActionScaling:
    """What 1.0 in a normalised command means, per tick of ``control_rate_hz``."""

    max_linear_m_s: float
    max_angular_rad_s: float
    control_rate_hz: float

    def __post_init__(self) -> None:
        if min(self.max_linear_m_s, self.max_angular_rad_s, self.control_rate_hz) <= 0:
            raise ValueError("action scaling values must be positive")


@dataclass(frozen=True)
class AdapterSpec:
    name: str
    scaling: ActionScaling
    observation_shapes: dict[str, tuple[int, ...]]
    joint_position_key: str  # observation key with joint angles (analysis uses joint space)
    ee_position_key: str  # observation key with the end-effector position in metres
    n_subtasks: int = 1


@dataclass(frozen=True)
class SentCommand:
    """What ``command`` actually sent, and why it differs from what was asked."""

    action: npt.NDArray[np.float64]  # (7,) normalised, after the safety clamp
    clamped: bool
    refused: bool  # the request was not finite/valid; the robot was held instead
    reason: str = ""


@dataclass(frozen=True)
class TaskProgress:
    success: bool
    highest_subtask: int  # 0 = none reached; n_subtasks = all


@dataclass(frozen=True)
class SimulatorModel:
    """A simulated robot's scene, for datasets that replay simulator states (robomimic).

    ``env_kwargs`` rebuild the environment with ``robosuite.make(env_name, **env_kwargs)`` (JSON
    values only); ``model_xml`` is the loaded MJCF model; ``state_dim`` the length of
    :meth:`RobotAdapter.simulator_state`.
    """

    env_name: str
    env_version: str
    env_kwargs: dict[str, Any]
    model_xml: str
    state_dim: int


def with_simulator(header: EpisodeHeader, simulator: SimulatorModel) -> EpisodeHeader:
    """``header`` of an episode whose ticks carry ``simulator``'s state (robomimic's ``states``),
    with its MJCF (``model_file``) and environment (``env_args``)."""
    env = {"env_name": simulator.env_name, "env_version": simulator.env_version}
    return replace(
        header,
        sim_state_dim=simulator.state_dim,
        sim_model_xml=simulator.model_xml,
        metadata={**header.metadata, SIM_ENV: {**env, "env_kwargs": simulator.env_kwargs}},
    )


class RobotAdapter(abc.ABC):
    """connect / reset / observe / command / hold / emergency_stop / close.

    A simulator also provides :meth:`simulator_model` and :meth:`simulator_state` (a real robot
    keeps the defaults, which return None).
    """

    @property
    @abc.abstractmethod
    def spec(self) -> AdapterSpec: ...

    @abc.abstractmethod
    def connect(self) -> None: ...

    @abc.abstractmethod
    def reset(self, seed: int | None = None) -> dict[str, Array]:
        """Start an episode; return the first observation."""

    @abc.abstractmethod
    def observe(self) -> dict[str, Array]: ...

    @abc.abstractmethod
    def command(self, action: Array) -> SentCommand:
        """Clamp, send and return what was sent. Non-finite input holds the robot."""

    @abc.abstractmethod
    def hold(self) -> None:
        """Stop moving (zero velocity), keep the gripper as it is."""

    @abc.abstractmethod
    def emergency_stop(self) -> None: ...

    @abc.abstractmethod
    def progress(self) -> TaskProgress: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    def simulator_model(self) -> SimulatorModel | None:
        """The simulated scene as it is now (after a reset); None for a real robot."""
        return None

    def simulator_state(self) -> Array | None:
        """The simulator's flattened state now, (state_dim,) float64; None for a real robot."""
        return None

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            self.hold()
        finally:
            self.close()
