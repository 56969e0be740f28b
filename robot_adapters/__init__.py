"""Robot adapters: one interface (``base.RobotAdapter``), one file per backend.

Importing this package imports neither robosuite nor the xArm SDK; ``connect()`` does.
"""

from robot_adapters.base import (
    ACTION_DIM,
    ActionScaling,
    AdapterError,
    AdapterFault,
    AdapterSpec,
    NotConnected,
    RobotAdapter,
    SentCommand,
    TaskProgress,
)
from robot_adapters.fake import FakeAdapter, FakeConfig
from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
from robot_adapters.safety import SafetyLimits, clamp_command
from robot_adapters.simulated_operator import OperatorProfile, SimulatedOperator

__all__ = [
    "ACTION_DIM",
    "ActionScaling",
    "AdapterError",
    "AdapterFault",
    "AdapterSpec",
    "FakeAdapter",
    "FakeConfig",
    "MujocoAdapter",
    "MujocoConfig",
    "NotConnected",
    "OperatorProfile",
    "RobotAdapter",
    "SafetyLimits",
    "SentCommand",
    "SimulatedOperator",
    "TaskProgress",
    "clamp_command",
]
