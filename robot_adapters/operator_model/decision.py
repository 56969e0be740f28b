"""When the person takes over and when they let go: the same rule under every method.

**Intervene.** While hands are off, the robot moves on the policy's action alone under every
arbitration mode (alpha = 1 without human input), so what the person watches is the same
function of the policy under every method. Evidence is the divergence of the robot's executed
motion from the person's intended motion,

    d_t = |intent_t - executed_t| / max(|intent_t|, 0.25),

smoothed by an EMA (a leaky accumulator); the person acts once the EMA has stayed above
``divergence_threshold`` (or the robot's gripper command has been clearly opposite to the one
they want) for ``decision_time_s``, or once the robot has barely moved while the
person wants motion for ``stall_s``. Accumulate-to-bound decisions: Ratcliff (1978), "A theory of
memory retrieval", Psychol. Rev. 85 (drift diffusion); Carpenter & Williams (1995), "Neural
computation of log likelihood in control of saccadic eye movements", Nature 377 (LATER).
Monitoring automation and stepping in when it drifts: Lee & See (2004), "Trust in automation",
Human Factors 46; Parasuraman & Riley (1997), Human Factors 39.

**Let go.** The release rule reads only the *task state* against the intent: the person's
current waypoint, the distance of the end effector to it, and the plan's phase (for a plan that
groups its steps into stages, as cupboard stowing's does, the stage and where it ends: a person
hands back after a sub-goal, not at every via-point). At onset it
notes the phase and the distance D0; it lets go once the plan's phase has advanced, or the
distance is at most ``release_fraction`` x D0 (or within the waypoint tolerance), for
``release_hold_s``, after at least ``min_intervention_s``; and always after
``max_intervention_s``. Then it waits ``cooldown_s`` (longer than the arbitration's release
smoothing, so the evidence of the next decision is the policy's motion again).

**Why the rule is the same under every method.** :meth:`InterventionDecision.update` takes no
mode, and while intervening it never reads the executed action nor the person's own command.
The old operator (``robot_adapters.simulated_operator``) let go when its plan and the executed
action agreed; under HG-DAgger the executed action *is* its command, so it agreed at once and
let go sooner by construction. Here, the same states give the same decisions whatever was
blended; an intervention that lasts longer under one method does so because the robot reached
the waypoint later, which is the method's effect, not the rule's.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from robot_adapters.operator_model.person import DecisionParams

Array = npt.NDArray[np.float64]
_WANTS_MOTION = 0.2  # intended speed (normalised) above which a motionless robot is a stall
_MOVING = 0.05  # executed speed (normalised) above which the robot is moving
# The robot's gripper command this far on the other side from the person's wish (opening while
# they want it closed, or holding on while they want it to let go) is divergence too: a person
# with nothing to move but the fingers (letting go of a can inside the cupboard) steps in then.
_GRIPPER_OPPOSED = 0.5


class DecisionInputs(NamedTuple):
    """What the decision reads at one tick."""

    intent_twist: Array  # (6,) the person's intended motion now
    executed: Array  # (6,) the arm action the robot executed last tick (read only while hands off)
    position_m: Array  # (3,) the end effector's position
    waypoint_m: Array  # (3,) the person's current waypoint (or where their current stage ends)
    phase: int  # index of the plan's phase or stage (increases as the task progresses)
    tolerance_m: float  # the person's waypoint tolerance
    intent_gripper: float = 0.0  # -1 open, +1 closed: what the person wants the fingers to do
    executed_gripper: float = 0.0  # the gripper action the robot executed last tick


def divergence(intent: npt.ArrayLike, executed: npt.ArrayLike) -> float:
    """0 when the executed motion is the intended one, about 1 or more when it is not."""
    p = np.asarray(intent, dtype=np.float64)[:6]
    e = np.asarray(executed, dtype=np.float64)[:6]
    return float(np.linalg.norm(p - e) / max(float(np.linalg.norm(p)), 0.25))


class InterventionDecision:
    """Intervene and let go (see the module docstring). One instance per person."""

    def __init__(self, params: DecisionParams, control_rate_hz: float) -> None:
        if control_rate_hz <= 0:
            raise ValueError("control_rate_hz must be positive")
        self.params = params
        self.rate_hz = control_rate_hz
        self.reset()

    def _ticks(self, seconds: float) -> int:
        return round(seconds * self.rate_hz)

    def reset(self) -> None:
        self.intervening = False
        self.intervention_ticks = 0
        self.last_reason = ""
        self._ema = 0.0
        self._trigger_ticks = 0
        self._stall_ticks = 0
        self._cooldown = 0
        self._progress_ticks = 0
        self._onset_phase = 0
        self._onset_distance_m = 0.0

    def update(self, inputs: DecisionInputs) -> bool:
        """Whether the person has their hands on the device this tick."""
        if self.intervening:
            self.intervention_ticks += 1
            self._update_release(inputs)
        else:
            self._update_trigger(inputs)
        return self.intervening

    def _update_trigger(self, inputs: DecisionInputs) -> None:
        p = self.params
        if self._cooldown > 0:
            self._cooldown -= 1
            return
        d = divergence(inputs.intent_twist, inputs.executed)
        self._ema = p.divergence_ema * self._ema + (1.0 - p.divergence_ema) * d
        wants = float(np.linalg.norm(inputs.intent_twist[:6])) > _WANTS_MOTION
        moving = float(np.linalg.norm(inputs.executed[:6])) > _MOVING
        self._stall_ticks = self._stall_ticks + 1 if wants and not moving else 0
        gripper_opposed = inputs.intent_gripper * inputs.executed_gripper < -_GRIPPER_OPPOSED
        diverged = self._ema > p.divergence_threshold or gripper_opposed
        stalled = self._stall_ticks >= self._ticks(p.stall_s)
        self._trigger_ticks = self._trigger_ticks + 1 if (diverged or stalled) else 0
        if self._trigger_ticks > self._ticks(p.decision_time_s):
            self.intervening = True
            self.intervention_ticks = 0
            self._progress_ticks = 0
            self._onset_phase = inputs.phase
            self._onset_distance_m = _distance(inputs)
            self.last_reason = "divergence" if diverged else "stall"

    def _update_release(self, inputs: DecisionInputs) -> None:
        p = self.params
        distance = _distance(inputs)
        goal = max(p.release_fraction * self._onset_distance_m, inputs.tolerance_m)
        progressed = inputs.phase > self._onset_phase or distance <= goal
        self._progress_ticks = self._progress_ticks + 1 if progressed else 0
        long_enough = self.intervention_ticks >= self._ticks(p.min_intervention_s)
        done = long_enough and self._progress_ticks >= self._ticks(p.release_hold_s)
        if done or self.intervention_ticks >= self._ticks(p.max_intervention_s):
            self.intervening = False
            self._ema = 0.0
            self._trigger_ticks = 0
            self._stall_ticks = 0
            self._cooldown = self._ticks(p.cooldown_s)


def _distance(inputs: DecisionInputs) -> float:
    return float(np.linalg.norm(np.asarray(inputs.waypoint_m) - np.asarray(inputs.position_m)))
