"""Operator model v2: a simulated person at the SpaceMouse, built from the human-operator literature.

Parts (one module each, sources in their docstrings and ``docs/operator-model.md``): ``intent``
and ``task_intents`` (the person's own plan; ``planners`` picks one per task), ``motor`` (delay,
intermittent corrections, preferred deflection, leakage, signal-dependent noise, neuromuscular
lag), ``adaptation`` (push harder while the robot lags), ``decision`` (intervene and let go, one
rule for every method), ``population`` (seeded expert and novice groups), ``simulated_person``
(the parts put together) and ``synthetic`` (episodes of a known person on the fake robot, for
checking ``operator-fit``).
"""

from robot_adapters.operator_model.adaptation import Adaptation, following
from robot_adapters.operator_model.decision import DecisionInputs, InterventionDecision, divergence
from robot_adapters.operator_model.intent import (
    ExpertIntent,
    FakeReachIntent,
    Intent,
    IntentSource,
    LiftIntent,
)
from robot_adapters.operator_model.motor import GROUPS, MotorModel, dominant_groups, leakage_matrix
from robot_adapters.operator_model.person import (
    AdaptationParams,
    DecisionParams,
    IntentParams,
    MotorParams,
    OperatorModelError,
    PersonParams,
)
from robot_adapters.operator_model.planners import make_intent
from robot_adapters.operator_model.population import (
    GROUP_SPECS,
    GroupSpec,
    Spread,
    group_spec,
    population,
    sample_person,
    with_means,
)
from robot_adapters.operator_model.simulated_person import SimulatedPerson, participant_key

__all__ = [
    "GROUPS",
    "GROUP_SPECS",
    "Adaptation",
    "AdaptationParams",
    "DecisionInputs",
    "DecisionParams",
    "ExpertIntent",
    "FakeReachIntent",
    "GroupSpec",
    "Intent",
    "IntentParams",
    "IntentSource",
    "InterventionDecision",
    "LiftIntent",
    "MotorModel",
    "MotorParams",
    "OperatorModelError",
    "PersonParams",
    "SimulatedPerson",
    "Spread",
    "divergence",
    "dominant_groups",
    "following",
    "group_spec",
    "leakage_matrix",
    "make_intent",
    "participant_key",
    "population",
    "sample_person",
    "with_means",
]
