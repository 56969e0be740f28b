"""Which planner a simulated person uses on which task: :func:`make_intent`.

A module of its own so that ``intent`` (the planners' shared types and Lift's planner) and
``task_intents`` (the other tasks' planners, built on those types) import in one direction only.
"""

from __future__ import annotations

from typing import Any

from robot_adapters.operator_model.intent import ExpertIntent, FakeReachIntent, IntentSource, LiftIntent
from robot_adapters.operator_model.person import IntentParams
from robot_adapters.operator_model.task_intents import DoorIntent, PickPlaceIntent


def make_intent(adapter: Any, params: IntentParams, control_rate_hz: float = 30.0) -> IntentSource:
    """The person's planner for the adapter's task (a connected adapter): the fake robot's reach,
    Lift, PickPlaceCan, Door or CupboardStowing
    (:class:`~robot_adapters.operator_model.cupboard_intent.CupboardIntent`); for any other
    robosuite task the scripted expert's plan (:class:`ExpertIntent`, which says so in its name)."""
    from robot_adapters.fake import FakeAdapter

    if isinstance(adapter, FakeAdapter):
        return FakeReachIntent(adapter, params)
    task = getattr(getattr(adapter, "task", None), "name", None)
    if task == "lift":
        return LiftIntent(adapter, params, control_rate_hz)
    if task == "pick_place_can":
        return PickPlaceIntent(adapter, params, control_rate_hz)
    if task == "door":
        return DoorIntent(adapter, params, control_rate_hz)
    if task == "cupboard_stowing":  # its module imports robosuite (the cupboard's geometry)
        from robot_adapters.operator_model.cupboard_intent import CupboardIntent

        return CupboardIntent(adapter, params, control_rate_hz)
    from robot_adapters.expert_registry import make_expert

    return ExpertIntent(make_expert(adapter))
