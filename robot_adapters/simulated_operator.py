"""A simulated SpaceMouse operator: watches the robot, intervenes, corrects, lets go.

Each tick the operator gets the action the robot actually executed (whatever the arbitration
mode blended) and asks its expert for the plan in the current state. It intervenes when the
executed motion diverges from the plan (an EMA of the per-tick divergence above
``divergence_threshold``) or when progress stalls (the plan wants motion, the robot barely
moves, for ``stall_s``), in both cases only after the condition has lasted the reaction
delay. While intervening it outputs the plan as a SpaceMouse would: delayed by the reaction
delay, scaled by ``gain``, only the ``max_groups`` DoF groups with the largest plan motion
(axis dominance), with seeded Gaussian noise and a per-axis deadzone. It lets go once the
plan and the motion have agreed for ``release_s`` after at least ``min_intervention_s``, then
waits ``cooldown_s`` before it may intervene again. Deterministic for a seed.

The expert is any object with ``act() -> (7,)`` for the current state (a scripted expert).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from server.core.protocol import OperatorInput

Array = npt.NDArray[Any]
GROUPS = ((0, 1), (2,), (3, 4, 5))  # xy, z, rot: the arbitration's default DoF groups


@dataclass(frozen=True)
class OperatorProfile:
    """How a (simulated) person operates. Times in seconds, commands normalised."""

    reaction_delay_s: float = 0.25
    noise_std: float = 0.03
    deadzone: float = 0.05  # per axis, like a SpaceMouse's dead band
    max_groups: int = 2  # DoF groups moved at once (axis dominance)
    gain: float = 1.0
    divergence_threshold: float = 0.45  # EMA of the per-tick divergence that triggers
    divergence_ema: float = 0.85  # weight of the previous EMA value
    stall_s: float = 2.0
    min_intervention_s: float = 1.0
    release_s: float = 0.5
    cooldown_s: float = 0.5

    def __post_init__(self) -> None:
        times = (
            self.reaction_delay_s,
            self.stall_s,
            self.min_intervention_s,
            self.release_s,
            self.cooldown_s,
        )
        if min(times) < 0:
            raise ValueError("operator times must be >= 0")
        if not 0 <= self.noise_std < 1 or not 0 <= self.deadzone < 1:
            raise ValueError("noise_std and deadzone must be in [0, 1)")
        if self.max_groups not in (1, 2, 3):
            raise ValueError("max_groups must be 1, 2 or 3")
        if not 0 < self.gain <= 2 or not self.divergence_threshold > 0:
            raise ValueError("gain must be in (0, 2] and divergence_threshold positive")
        if not 0 <= self.divergence_ema < 1:
            raise ValueError("divergence_ema must be in [0, 1)")


PRESETS: dict[str, OperatorProfile] = {
    "expert": OperatorProfile(),
    "novice": OperatorProfile(
        reaction_delay_s=0.6,
        noise_std=0.12,
        deadzone=0.08,
        max_groups=1,
        gain=0.7,
        divergence_threshold=0.6,
        stall_s=3.5,
        min_intervention_s=1.5,
        release_s=0.3,
        cooldown_s=1.0,
    ),
}


def profile_from_name(name: str, **overrides: Any) -> OperatorProfile:
    try:
        base = PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown operator preset {name!r}; valid: {', '.join(sorted(PRESETS))}") from None
    return replace(base, **overrides)


def divergence(plan: Array, executed: Array) -> float:
    """0 when the executed motion matches the plan, about 1 or more when it does not."""
    p, e = np.asarray(plan[:6], dtype=np.float64), np.asarray(executed[:6], dtype=np.float64)
    scale = max(float(np.linalg.norm(p)), 0.25)
    return float(np.linalg.norm(p - e) / scale)


class SimulatedOperator:
    """One simulated person. Call ``step`` once per control tick."""

    def __init__(
        self,
        expert: Any,
        profile: OperatorProfile | None = None,
        control_rate_hz: float = 30.0,
        seed: int = 0,
    ) -> None:
        if control_rate_hz <= 0:
            raise ValueError("control_rate_hz must be positive")
        self.expert = expert
        self.profile = profile or PRESETS["expert"]
        self.rate_hz = control_rate_hz
        self.seed = seed
        # The input sequence number is the device connection's, not the episode's: like a
        # browser page, it keeps counting across episodes. (The server ignores an input older
        # than the last one it accepted, so restarting at 0 each episode silenced the operator
        # for every episode after the first.)
        self.seq = 0
        self.reset(seed)

    def _ticks(self, seconds: float) -> int:
        return round(seconds * self.rate_hz)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.seed = seed
        self._rng = np.random.default_rng(self.seed)
        delay = self._ticks(self.profile.reaction_delay_s)
        self._plans: deque[Array] = deque(maxlen=delay + 1)
        self._ema = 0.0
        self._trigger_ticks = 0
        self._stall_ticks = 0
        self._agree_ticks = 0
        self._cooldown = 0
        self.intervening = False
        self.intervention_ticks = 0
        self.n_interventions = 0
        self.total_intervention_ticks = 0
        self.last_reason = ""

    def step(self, executed: Array) -> OperatorInput:
        """React to the action the robot executed last tick; return the device state now."""
        p = self.profile
        plan = np.asarray(self.expert.act(), dtype=np.float64)
        self._plans.append(plan)
        executed = np.asarray(executed, dtype=np.float64)
        d = divergence(plan, executed)
        self._ema = p.divergence_ema * self._ema + (1 - p.divergence_ema) * d
        wants_motion = float(np.linalg.norm(plan[:6])) > 0.2
        moving = float(np.linalg.norm(executed[:6])) > 0.05
        self._stall_ticks = self._stall_ticks + 1 if wants_motion and not moving else 0
        if self.intervening:
            self._update_release(d)
        else:
            self._update_trigger()
        self.seq += 1
        if not self.intervening:
            return OperatorInput(seq=self.seq, twist=(0.0,) * 6)
        self.intervention_ticks += 1
        self.total_intervention_ticks += 1
        delayed = self._plans[0]
        twist = self._shape(delayed[:6])
        gripper = float(np.clip(delayed[6], -1.0, 1.0))
        return OperatorInput(
            seq=self.seq, twist=tuple(float(v) for v in twist), gripper=gripper, gripper_active=True
        )

    def human_action(self, command: OperatorInput) -> Array | None:
        """(7,) action for ``server.core.arbitration.arbitrate`` (``None`` when hands are off)."""
        if not self.intervening and not command.gripper_active:
            return None
        return np.array([*command.twist, command.gripper])

    # ------------------------------------------------------------------ internals

    def _update_trigger(self) -> None:
        p = self.profile
        if self._cooldown > 0:
            self._cooldown -= 1
            self._trigger_ticks = 0
            return
        diverged = self._ema > p.divergence_threshold
        stalled = self._stall_ticks >= self._ticks(p.stall_s)
        self._trigger_ticks = self._trigger_ticks + 1 if (diverged or stalled) else 0
        if self._trigger_ticks > self._ticks(p.reaction_delay_s):
            self.intervening = True
            self.intervention_ticks = 0
            self._agree_ticks = 0
            self.n_interventions += 1
            self.last_reason = "divergence" if diverged else "stall"

    def _update_release(self, d: float) -> None:
        p = self.profile
        self._agree_ticks = self._agree_ticks + 1 if d < 0.5 * p.divergence_threshold else 0
        long_enough = self.intervention_ticks >= self._ticks(p.min_intervention_s)
        if long_enough and self._agree_ticks >= self._ticks(p.release_s):
            self.intervening = False
            self._ema = 0.0
            self._stall_ticks = 0
            self._cooldown = self._ticks(p.cooldown_s)

    def _shape(self, plan: Array) -> Array:
        p = self.profile
        magnitude = np.array([np.linalg.norm(plan[list(g)]) for g in GROUPS])
        keep = np.argsort(-magnitude, kind="stable")[: p.max_groups]
        twist = np.zeros(6)
        for index in keep:
            if magnitude[index] > 0:
                idx = list(GROUPS[index])
                twist[idx] = plan[idx]
        twist = twist * p.gain + self._rng.normal(0.0, p.noise_std, 6) * (twist != 0)
        twist[np.abs(twist) < p.deadzone] = 0.0
        return np.asarray(np.clip(twist, -1.0, 1.0), dtype=np.float64)
