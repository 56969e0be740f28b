"""Which scripted expert drives which task: :func:`make_expert`.

A module of its own so that ``experts`` (the base class and the single-object experts) and
``cupboard_expert`` (which builds on that base) import each other in one direction only.
"""

from __future__ import annotations

from typing import Any

from robot_adapters.cupboard_expert import CupboardExpert
from robot_adapters.experts import DoorExpert, ExpertError, LiftExpert, PickPlaceExpert, ScriptedExpert


def make_expert(adapter: Any) -> ScriptedExpert:
    """The scripted expert for the adapter's task (a connected ``MujocoAdapter``)."""
    task = getattr(getattr(adapter, "task", None), "name", None)
    experts: dict[str, type[ScriptedExpert]] = {
        "lift": LiftExpert,
        "pick_place_can": PickPlaceExpert,
        "door": DoorExpert,
        "cupboard_stowing": CupboardExpert,
    }
    if task not in experts:
        valid = ", ".join(sorted(experts))
        raise ExpertError(f"no scripted expert for task {task!r}; experts exist for: {valid}")
    return experts[task](adapter)
