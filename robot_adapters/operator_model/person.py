"""The parameters of one simulated person: intent, motor system, adaptation and decisions.

Every value is in SI units (seconds, metres) or a normalised SpaceMouse deflection in [0, 1]
(1 = the device's stop). The sources of each mechanism are in the module that implements it
and in ``docs/operator-model.md``; the population spreads (which person gets which value) are
in :mod:`robot_adapters.operator_model.population`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


class OperatorModelError(ValueError):
    """A parameter of the operator model that cannot describe a person (says which and why)."""


def _check(name: str, value: float, lo: float, hi: float) -> None:
    if not (math.isfinite(value) and lo <= value <= hi):
        raise OperatorModelError(f"{name} must be in [{lo}, {hi}], got {value}")


@dataclass(frozen=True)
class IntentParams:
    """The person's own plan for the task: waypoints and gains (not the demos' expert's)."""

    hover_m: float = 0.09
    """Height above the object the person lines up at before descending [m]."""
    approach_offset_m: tuple[float, float] = (0.0, 0.0)
    """Horizontal offset of the lining-up point from straight above the object [m]."""
    grasp_offset_m: float = 0.0
    """Height of the grasp point above the object's centre [m]."""
    lift_height_m: float = 0.18
    """Height above the table the person lifts the object to [m]."""
    gain_per_m: float = 6.0
    """Intended speed (normalised) per metre of position error; capped at 1."""
    rotation_gain_per_rad: float = 1.2
    """Intended rotation speed (normalised) per radian of orientation error; capped at 1."""
    waypoint_tolerance_m: float = 0.015
    """Distance at which the person takes a waypoint as reached [m]."""
    grasp_dwell_s: float = 0.4
    """Time the person holds the gripper closed before lifting [s]."""
    approach_funnel_m: float = 0.0
    """Radius of the person's approach funnel over a grasp point [m]: within it they already
    descend while still lining up, the height over the grasp shrinking with the horizontal
    error (``intent.funnel_point``). 0: line up at the hover height first, then descend."""
    yaw_lookahead_s: float = 0.0
    """How far ahead the person extrapolates the wrist's turning when choosing which of an
    object's equivalent grasp yaws to aim for [s] (``intent.GraspYaw``). 0: the one nearest the
    wrist's yaw now."""

    def __post_init__(self) -> None:
        _check("hover_m", self.hover_m, 0.02, 0.3)
        _check("grasp_offset_m", self.grasp_offset_m, -0.03, 0.03)
        _check("lift_height_m", self.lift_height_m, 0.05, 0.4)
        _check("gain_per_m", self.gain_per_m, 0.5, 50.0)
        _check("rotation_gain_per_rad", self.rotation_gain_per_rad, 0.05, 10.0)
        _check("waypoint_tolerance_m", self.waypoint_tolerance_m, 0.002, 0.1)
        _check("grasp_dwell_s", self.grasp_dwell_s, 0.0, 3.0)
        _check("approach_funnel_m", self.approach_funnel_m, 0.0, 0.3)
        _check("yaw_lookahead_s", self.yaw_lookahead_s, 0.0, 2.0)
        if len(self.approach_offset_m) != 2:
            raise OperatorModelError("approach_offset_m needs two values (x, y)")
        for value in self.approach_offset_m:
            _check("approach_offset_m", value, -0.1, 0.1)


@dataclass(frozen=True)
class MotorParams:
    """The hand on the device: delay, lag, intermittency, deflection, noise, leakage."""

    reaction_delay_s: float = 0.25
    """Visuomotor delay from what the person sees to the motor command [s]."""
    lag_time_constant_s: float = 0.1
    """Time constant of the first-order neuromuscular lag [s]."""
    correction_interval_s: float = 0.3
    """Mean open-loop interval between intermittent corrections [s]."""
    refractory_s: float = 0.15
    """Shortest interval between two corrections (psychological refractory period) [s]."""
    event_angle_rad: float = 0.5
    """A change of intended direction this large triggers a correction before the interval [rad]."""
    preferred_deflection: float = 0.45
    """Mean deflection the person pushes at when moving at full intended speed (1 = stop)."""
    deflection_sd: float = 0.12
    """SD of the deflection chosen at each correction."""
    noise_coefficient: float = 0.08
    """Signal-dependent noise: SD of each axis' command = coefficient x its magnitude."""
    leakage: float = 0.06
    """Cross-axis leakage: fraction of each axis' command that leaks into the others."""
    max_groups: int = 2
    """DoF groups ({x,y}, {z}, {roll,pitch,yaw}) the person moves at once."""

    def __post_init__(self) -> None:
        _check("reaction_delay_s", self.reaction_delay_s, 0.0, 1.5)
        _check("lag_time_constant_s", self.lag_time_constant_s, 0.0, 1.0)
        _check("correction_interval_s", self.correction_interval_s, 0.0, 3.0)
        _check("refractory_s", self.refractory_s, 0.0, 2.0)
        _check("event_angle_rad", self.event_angle_rad, 0.0, math.pi)
        _check("preferred_deflection", self.preferred_deflection, 0.02, 1.0)
        _check("deflection_sd", self.deflection_sd, 0.0, 1.0)
        _check("noise_coefficient", self.noise_coefficient, 0.0, 1.0)
        _check("leakage", self.leakage, 0.0, 0.5)
        if self.max_groups not in (1, 2, 3):
            raise OperatorModelError(f"max_groups must be 1, 2 or 3, got {self.max_groups}")


@dataclass(frozen=True)
class AdaptationParams:
    """Pushing harder while the robot lags the intended motion, easing off when it follows."""

    up_rate_per_s: float = 2.5
    """Gain increase per second per unit of lag beyond the tolerance [1/s]."""
    down_rate_per_s: float = 1.5
    """Rate at which the gain relaxes back to 1 while the robot follows [1/s]."""
    lag_tolerance: float = 0.2
    """Fraction of the command the robot may fall short of before the person pushes harder."""
    max_gain: float = 2.2
    """Largest multiple of the chosen deflection the person will push to."""
    min_gain: float = 0.6
    """Smallest multiple (the robot moving more than asked makes the person ease off)."""

    def __post_init__(self) -> None:
        _check("up_rate_per_s", self.up_rate_per_s, 0.0, 50.0)
        _check("down_rate_per_s", self.down_rate_per_s, 0.0, 50.0)
        _check("lag_tolerance", self.lag_tolerance, 0.0, 1.0)
        _check("max_gain", self.max_gain, 1.0, 10.0)
        _check("min_gain", self.min_gain, 0.05, 1.0)


@dataclass(frozen=True)
class DecisionParams:
    """When the person takes over and when they let go: one rule for every method."""

    divergence_threshold: float = 0.45
    """EMA of the robot's divergence from the intent above which the person gets ready to act."""
    divergence_ema: float = 0.85
    """Weight of the previous EMA value (per tick)."""
    decision_time_s: float = 0.3
    """How long the evidence must last before the person acts [s]."""
    stall_s: float = 2.0
    """The robot barely moving while the person wants motion for this long also triggers [s]."""
    release_fraction: float = 0.35
    """Let go once the distance to the waypoint fell to this fraction of its value at onset."""
    release_hold_s: float = 0.3
    """The release condition must hold this long [s]."""
    min_intervention_s: float = 0.8
    """Shortest intervention [s]."""
    max_intervention_s: float = 8.0
    """Longest intervention: the person hands back whatever the state [s]."""
    cooldown_s: float = 0.8
    """Time after letting go before the person may take over again [s]."""

    def __post_init__(self) -> None:
        _check("divergence_threshold", self.divergence_threshold, 0.01, 5.0)
        _check("divergence_ema", self.divergence_ema, 0.0, 0.999)
        _check("decision_time_s", self.decision_time_s, 0.0, 5.0)
        _check("stall_s", self.stall_s, 0.0, 30.0)
        _check("release_fraction", self.release_fraction, 0.0, 1.0)
        _check("release_hold_s", self.release_hold_s, 0.0, 5.0)
        _check("min_intervention_s", self.min_intervention_s, 0.0, 30.0)
        _check("max_intervention_s", self.max_intervention_s, 0.1, 120.0)
        _check("cooldown_s", self.cooldown_s, 0.0, 30.0)
        if self.max_intervention_s < self.min_intervention_s:
            raise OperatorModelError("max_intervention_s must be >= min_intervention_s")


@dataclass(frozen=True)
class PersonParams:
    """One simulated person: a participant id (a random effect in analyses) and their parameters."""

    participant_id: str = "person-0"
    """Pseudonymous id, recorded as the episode's participant."""
    group: str = "expert"
    """Population group the person was drawn from (expert, novice, custom)."""
    intent: IntentParams = field(default_factory=IntentParams)
    motor: MotorParams = field(default_factory=MotorParams)
    adaptation: AdaptationParams = field(default_factory=AdaptationParams)
    decision: DecisionParams = field(default_factory=DecisionParams)

    def __post_init__(self) -> None:
        if not self.participant_id or "/" in self.participant_id:
            raise OperatorModelError(f"bad participant_id {self.participant_id!r}")
