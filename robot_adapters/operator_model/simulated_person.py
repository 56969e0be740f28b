"""One simulated person at the SpaceMouse: intent -> decision -> adaptation -> motor, per tick.

A drop-in for ``robot_adapters.simulated_operator.SimulatedOperator`` (same ``step`` /
``reset`` / ``human_action`` and counters), built from the operator model's parts:

* :mod:`~robot_adapters.operator_model.intent`: what the person wants (their own waypoints);
* :mod:`~robot_adapters.operator_model.decision`: whether their hands are on the device
  (one rule for every method);
* :mod:`~robot_adapters.operator_model.adaptation`: how much harder they push because the
  robot lags their command;
* :mod:`~robot_adapters.operator_model.motor`: delay, intermittent corrections, preferred
  deflection, leakage, signal-dependent noise, neuromuscular lag.

Deterministic for a (person, seed): the person's fixed traits (their leakage pattern) come from
the participant id, the episode's noise from the seed.
"""

from __future__ import annotations

import zlib
from collections import deque

import numpy as np
import numpy.typing as npt

from robot_adapters.operator_model.adaptation import Adaptation
from robot_adapters.operator_model.decision import DecisionInputs, InterventionDecision
from robot_adapters.operator_model.intent import Intent, IntentSource
from robot_adapters.operator_model.motor import MotorModel
from robot_adapters.operator_model.person import PersonParams
from server.core.protocol import OperatorInput

Array = npt.NDArray[np.float64]


def participant_key(participant_id: str) -> int:
    """A stable 32-bit number for a participant id (seeds the person's fixed traits)."""
    return zlib.crc32(participant_id.encode())


class SimulatedPerson:
    """One simulated person. Call :meth:`step` once per control tick."""

    def __init__(
        self,
        intent: IntentSource,
        person: PersonParams | None = None,
        control_rate_hz: float = 30.0,
        seed: int = 0,
    ) -> None:
        if control_rate_hz <= 0:
            raise ValueError("control_rate_hz must be positive")
        self.intent = intent
        self.person = person or PersonParams()
        self.rate_hz = control_rate_hz
        self.seed = seed
        self.seq = 0  # the device connection's sequence number: it keeps counting across episodes
        self.reset(seed)

    @property
    def participant_id(self) -> str:
        return self.person.participant_id

    def reset(self, seed: int | None = None) -> None:
        """A new episode: plan, hands, gain and noise restart (the person stays the same)."""
        if seed is not None:
            self.seed = seed
        key = participant_key(self.person.participant_id)
        traits = np.random.default_rng([key, 0])  # the person's fixed leakage pattern
        self.motor = MotorModel(self.person.motor, self.rate_hz, traits)
        self.motor.rng = np.random.default_rng([key, 1, self.seed])  # this episode's noise
        self.adaptation = Adaptation(self.person.adaptation, self.rate_hz, self.motor.delay_ticks)
        self.decision = InterventionDecision(self.person.decision, self.rate_hz)
        self.intent.reset()
        self._grippers: deque[float] = deque(maxlen=self.motor.delay_ticks + 1)
        self._last_command = np.zeros(6)
        self.intervening = False
        self.intervention_ticks = 0
        self.n_interventions = 0
        self.total_intervention_ticks = 0
        self.last_intent: Intent | None = None

    @property
    def last_reason(self) -> str:
        return self.decision.last_reason

    def step(self, executed: npt.ArrayLike) -> OperatorInput:
        """React to the action the robot executed last tick; return the device state now."""
        executed_all = np.asarray(executed, dtype=np.float64)
        executed_arm = executed_all[:6]
        executed_gripper = float(executed_all[6]) if executed_all.size > 6 else 0.0
        intent = self.intent.plan()
        self.last_intent = intent
        self._grippers.append(intent.gripper)
        was = self.intervening
        self.intervening = self.decision.update(
            DecisionInputs(
                intent.twist,
                executed_arm,
                intent.position_m,
                intent.waypoint_m if intent.stage_goal_m is None else intent.stage_goal_m,
                intent.phase if intent.stage is None else intent.stage,
                intent.tolerance_m,
                intent.gripper,
                executed_gripper,
            )
        )
        if self.intervening and not was:
            self.n_interventions += 1
            self.intervention_ticks = 0
            self.adaptation.reset()
        gain = self.adaptation.update(self._last_command, executed_arm) if self.intervening and was else 1.0
        twist = self.motor.step(intent.twist, gain, self.intervening)
        self._last_command = twist
        self.seq += 1
        if not self.intervening:
            return OperatorInput(seq=self.seq, twist=(0.0,) * 6)
        self.intervention_ticks += 1
        self.total_intervention_ticks += 1
        gripper = float(np.clip(self._grippers[0], -1.0, 1.0))
        return OperatorInput(
            seq=self.seq, twist=tuple(float(v) for v in twist), gripper=gripper, gripper_active=True
        )

    def human_action(self, command: OperatorInput) -> Array | None:
        """(7,) action for ``server.core.arbitration.arbitrate`` (``None`` when hands are off)."""
        if not self.intervening and not command.gripper_active:
            return None
        return np.array([*command.twist, command.gripper])
