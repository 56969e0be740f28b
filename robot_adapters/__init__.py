"""Robot adapters: one interface (``base.RobotAdapter``), one file per backend."""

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

__all__ = [
    "ACTION_DIM",
    "ActionScaling",
    "AdapterError",
    "AdapterFault",
    "AdapterSpec",
    "NotConnected",
    "RobotAdapter",
    "SentCommand",
    "TaskProgress",
]
