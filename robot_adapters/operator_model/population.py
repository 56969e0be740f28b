"""Seeded populations of simulated people: the "expert" and "novice" groups.

Each group is a distribution over :class:`~robot_adapters.operator_model.person.PersonParams`:
every trait a normal (mean, SD) truncated to a plausible range. Person ``i`` of group ``g``
under population seed ``s`` is always the same person (``participant_id = "g-s-i"``), so a
simulated study can treat participant as a random effect, as the paper's user study did.

Where the means come from (sources in the motor, adaptation and decision modules, and in
``docs/operator-model.md``): reaction delays of 0.2-0.3 s for practised operators and longer,
more variable ones for novices (McRuer & Jex 1967; Luce 1986); neuromuscular lag about 0.1 s
(McRuer et al. 1965); about 2-3 corrections per second (Craik 1947; Loram & Lakie 2002);
force noise CV of 5-15% (Jones, Hamilton & Wolpert 2002), larger for unpractised hands; and
the preferred deflection and the adaptation rate, which no paper gives for a SpaceMouse (the
bisection on the deflection, ``bench/operator_calibration.py``, found alpha flat in it and left
the literature guesses). The approach funnel and the grasp-yaw look-ahead were fitted jointly
against the paper's behaviour statistic (mean alpha during BlenDAgger interventions 0.50 for
experts, 0.57 for novices; ``bench/operator_joint_fit.py``); nothing here was chosen on task
outcomes (``docs/results/operator-calibration.md``). Novices also move one DoF group at a
time more often, leak more across axes, and take longer to decide.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Final

import numpy as np

from robot_adapters.operator_model.person import (
    AdaptationParams,
    DecisionParams,
    IntentParams,
    MotorParams,
    OperatorModelError,
    PersonParams,
)


@dataclass(frozen=True)
class Spread:
    """A trait's distribution over people: normal(mean, sd) truncated to [lo, hi]."""

    mean: float
    sd: float
    lo: float
    hi: float

    def __post_init__(self) -> None:
        if not (self.lo <= self.mean <= self.hi) or self.sd < 0:
            raise OperatorModelError(f"bad spread {self}: need lo <= mean <= hi and sd >= 0")

    def sample(self, rng: np.random.Generator) -> float:
        if self.sd == 0:
            return self.mean
        for _ in range(100):  # rejection: the ranges hold most of the mass
            value = float(rng.normal(self.mean, self.sd))
            if self.lo <= value <= self.hi:
                return value
        return float(np.clip(rng.normal(self.mean, self.sd), self.lo, self.hi))


@dataclass(frozen=True)
class GroupSpec:
    """The traits of a population group, one :class:`Spread` each (units as in PersonParams)."""

    name: str
    reaction_delay_s: Spread
    lag_time_constant_s: Spread
    correction_interval_s: Spread
    preferred_deflection: Spread
    deflection_sd: Spread
    noise_coefficient: Spread
    leakage: Spread
    adaptation_up_rate_per_s: Spread
    decision_time_s: Spread
    divergence_threshold: Spread
    p_single_group: float  # probability a person moves one DoF group at a time (else two)
    hover_m: Spread
    approach_offset_m: Spread  # per axis (x, y)
    lift_height_m: Spread
    gain_per_m: Spread
    rotation_gain_per_rad: Spread
    waypoint_tolerance_m: Spread
    decision: DecisionParams = field(default_factory=DecisionParams)  # shared decision timings
    # Traits added after the first populations were run are drawn after all the others, so the
    # people of those runs keep every earlier trait (same seed, same person).
    approach_funnel_m: Spread = Spread(0.0, 0.0, 0.0, 0.0)
    yaw_lookahead_s: Spread = Spread(0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not 0.0 <= self.p_single_group <= 1.0:
            raise OperatorModelError("p_single_group must be a probability")


GROUP_SPECS: Final[dict[str, GroupSpec]] = {
    "expert": GroupSpec(
        name="expert",
        reaction_delay_s=Spread(0.22, 0.03, 0.15, 0.32),
        lag_time_constant_s=Spread(0.10, 0.02, 0.05, 0.16),
        correction_interval_s=Spread(0.30, 0.06, 0.15, 0.5),
        preferred_deflection=Spread(0.42, 0.08, 0.15, 0.8),
        deflection_sd=Spread(0.12, 0.03, 0.03, 0.25),
        noise_coefficient=Spread(0.07, 0.02, 0.02, 0.15),
        leakage=Spread(0.05, 0.02, 0.0, 0.12),
        adaptation_up_rate_per_s=Spread(2.5, 0.6, 0.5, 5.0),
        decision_time_s=Spread(0.30, 0.08, 0.1, 0.6),
        divergence_threshold=Spread(0.45, 0.08, 0.25, 0.7),
        p_single_group=0.2,
        hover_m=Spread(0.08, 0.015, 0.05, 0.12),
        approach_offset_m=Spread(0.0, 0.015, -0.04, 0.04),
        lift_height_m=Spread(0.18, 0.03, 0.1, 0.26),
        gain_per_m=Spread(6.0, 1.0, 3.0, 10.0),
        rotation_gain_per_rad=Spread(1.2, 0.25, 0.5, 2.0),
        waypoint_tolerance_m=Spread(0.012, 0.003, 0.006, 0.02),
        # Fitted jointly against the paper's alpha (bench/operator_joint_fit.py, 2026-12-20).
        approach_funnel_m=Spread(0.08, 0.02, 0.04, 0.12),
        yaw_lookahead_s=Spread(1.0, 0.25, 0.5, 1.5),
    ),
    "novice": GroupSpec(
        name="novice",
        reaction_delay_s=Spread(0.30, 0.05, 0.2, 0.45),
        lag_time_constant_s=Spread(0.12, 0.03, 0.06, 0.2),
        correction_interval_s=Spread(0.40, 0.08, 0.2, 0.7),
        preferred_deflection=Spread(0.38, 0.10, 0.12, 0.85),
        deflection_sd=Spread(0.16, 0.04, 0.05, 0.3),
        noise_coefficient=Spread(0.12, 0.03, 0.04, 0.25),
        leakage=Spread(0.10, 0.03, 0.02, 0.2),
        adaptation_up_rate_per_s=Spread(2.0, 0.7, 0.3, 5.0),
        decision_time_s=Spread(0.45, 0.12, 0.15, 0.9),
        divergence_threshold=Spread(0.70, 0.1, 0.3, 0.85),  # the joint fit (was 0.55, a guess)
        p_single_group=0.5,
        hover_m=Spread(0.10, 0.025, 0.05, 0.16),
        approach_offset_m=Spread(0.0, 0.025, -0.06, 0.06),
        lift_height_m=Spread(0.16, 0.04, 0.08, 0.28),
        gain_per_m=Spread(4.5, 1.2, 2.0, 9.0),
        rotation_gain_per_rad=Spread(0.9, 0.3, 0.3, 2.0),
        waypoint_tolerance_m=Spread(0.016, 0.004, 0.008, 0.03),
        decision=DecisionParams(min_intervention_s=1.0, release_hold_s=0.4, cooldown_s=1.0),
        approach_funnel_m=Spread(0.12, 0.03, 0.06, 0.18),  # the joint fit
        yaw_lookahead_s=Spread(1.0, 0.25, 0.5, 1.5),
    ),
}


def group_spec(name: str) -> GroupSpec:
    """The named group; the error lists the valid names."""
    try:
        return GROUP_SPECS[name]
    except KeyError:
        raise OperatorModelError(
            f"unknown operator group {name!r}; valid: {', '.join(sorted(GROUP_SPECS))}"
        ) from None


def sample_person(spec: GroupSpec | str, index: int, seed: int = 0) -> PersonParams:
    """Person ``index`` of the group under population ``seed`` (always the same person)."""
    group = group_spec(spec) if isinstance(spec, str) else spec
    if index < 0 or seed < 0:
        raise OperatorModelError("person index and population seed must be >= 0")
    rng = np.random.default_rng([seed, index, sum(map(ord, group.name))])
    s = group
    intent = IntentParams(
        hover_m=s.hover_m.sample(rng),
        approach_offset_m=(s.approach_offset_m.sample(rng), s.approach_offset_m.sample(rng)),
        lift_height_m=s.lift_height_m.sample(rng),
        gain_per_m=s.gain_per_m.sample(rng),
        rotation_gain_per_rad=s.rotation_gain_per_rad.sample(rng),
        waypoint_tolerance_m=s.waypoint_tolerance_m.sample(rng),
    )
    motor = MotorParams(
        reaction_delay_s=s.reaction_delay_s.sample(rng),
        lag_time_constant_s=s.lag_time_constant_s.sample(rng),
        correction_interval_s=s.correction_interval_s.sample(rng),
        preferred_deflection=s.preferred_deflection.sample(rng),
        deflection_sd=s.deflection_sd.sample(rng),
        noise_coefficient=s.noise_coefficient.sample(rng),
        leakage=s.leakage.sample(rng),
        max_groups=1 if rng.random() < s.p_single_group else 2,
    )
    adaptation = AdaptationParams(up_rate_per_s=s.adaptation_up_rate_per_s.sample(rng))
    decision = replace(
        s.decision,
        decision_time_s=s.decision_time_s.sample(rng),
        divergence_threshold=s.divergence_threshold.sample(rng),
    )
    intent = replace(intent, approach_funnel_m=s.approach_funnel_m.sample(rng))
    intent = replace(intent, yaw_lookahead_s=s.yaw_lookahead_s.sample(rng))
    return PersonParams(f"{group.name}-{seed}-{index}", group.name, intent, motor, adaptation, decision)


def population(spec: GroupSpec | str, n: int, seed: int = 0) -> tuple[PersonParams, ...]:
    """``n`` people of the group (person 0 .. n-1 under ``seed``)."""
    if n < 1:
        raise OperatorModelError(f"a population needs at least one person, got {n}")
    return tuple(sample_person(spec, i, seed) for i in range(n))


def with_means(spec: GroupSpec, **means: float) -> GroupSpec:
    """``spec`` with the named traits' means moved (their SD and range kept, the range widened
    to hold the new mean); how the calibration searches the population."""
    changes: dict[str, Any] = {}
    for name, mean in means.items():
        old = getattr(spec, name, None)
        if not isinstance(old, Spread):
            raise OperatorModelError(f"{name!r} is not a trait of GroupSpec")
        changes[name] = Spread(mean, old.sd, min(old.lo, mean), max(old.hi, mean))
    return replace(spec, **changes)
