"""The hand on the SpaceMouse: from the intended motion to the device's deflection.

One tick, in order (each step a mechanism from the human-operator literature):

1. **Reaction delay** (``reaction_delay_s``, about 0.2-0.3 s). The person acts on what they
   saw ``tau`` ago: the intent enters a FIFO and leaves it ``round(tau * rate)`` ticks later.
   McRuer & Jex (1967), "A review of quasi-linear pilot models", IEEE Trans. HFE 8(3): the
   effective time delay tau_e of the crossover model is 0.1-0.3 s, larger for less practised
   operators; simple visual reaction times are about 0.2-0.25 s (Luce 1986, "Response Times").
2. **Intermittent corrections.** The person does not update the command continuously: a new
   command is planned at correction instants, held in between (a zero-order hold). Instants
   come after an open-loop interval drawn around ``correction_interval_s`` (gamma, shape 4), or
   earlier when the intended direction turned by more than ``event_angle_rad`` (event-driven),
   never sooner than ``refractory_s`` after the previous one. Craik (1947), "Theory of the human
   operator in control systems", Br. J. Psychol. 38 (intermittency about 2 per second);
   Loram & Lakie (2002), J. Physiol. 545 (2-3 ballistic adjustments per second in balance);
   Gawthrop, Loram, Lakie & Gollee (2011), "Intermittent control: a computational theory of
   human control", Biol. Cybern. 104 (event-driven intermittent control, refractory period).
3. **Preferred deflection.** At each correction the person chooses how hard to push:
   ``m ~ N(preferred_deflection, deflection_sd)`` truncated to [0.05, 1], times the intended
   speed (at most 1), times the adaptation gain (``adaptation.py``). People rarely hold an
   isometric 6-DoF device at its stop; Zhai (1998), "User performance in relation to 3D input
   device design", Computer Graphics 32(4), on rate control with isometric devices. The mean
   and SD are fitted to behaviour (``bench/operator_calibration.py``).
4. **Axis dominance.** Only the ``max_groups`` DoF groups with the largest command are moved.
5. **Cross-axis leakage.** A fixed per-person matrix leaks ``leakage`` of each axis into the
   others (pushing forward also tilts the cap): Zhai & Milgram (1998), "Quantifying
   coordination in multiple DOF movement", CHI '98 (6-DoF inputs are never perfectly separable).
6. **Signal-dependent noise.** Each axis gets Gaussian noise with SD ``noise_coefficient`` x its
   magnitude: Harris & Wolpert (1998), "Signal-dependent noise determines motor planning",
   Nature 394; Jones, Hamilton & Wolpert (2002), J. Neurophysiol. 88 (force SD grows linearly
   with force).
7. **Neuromuscular lag.** The noisy command passes a first-order lag with time constant
   ``lag_time_constant_s`` (about 0.1 s): McRuer, Graham, Krendel & Reisener (1965), NASA
   report on human pilot dynamics (neuromuscular lag T_N about 0.1 s). Discretised exactly:
   y_t = a y_{t-1} + (1 - a) u_t with a = exp(-dt / T).
8. **The stop.** Each axis is clipped to [-1, 1].

While the person's hands are off the device the output is zero and the hold and lag restart at
the next onset; the delay FIFO keeps running (the person keeps watching).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Final

import numpy as np
import numpy.typing as npt

from robot_adapters.operator_model.person import MotorParams

Array = npt.NDArray[np.float64]
GROUPS: Final = ((0, 1), (2,), (3, 4, 5))  # the arbitration's default DoF groups
_INTERVAL_SHAPE: Final = 4.0  # gamma shape of the open-loop intervals (CV 0.5)
_MIN_DEFLECTION: Final = 0.05


def leakage_matrix(leakage: float, rng: np.random.Generator) -> Array:
    """(6, 6) I + leakage x a fixed random off-diagonal pattern, each column's leak of norm ``leakage``.

    Column j is where a push on axis j goes: itself, plus ``leakage`` spread over the other axes
    (more into its own kind, translation or rotation, as a cap tilts when pushed).
    """
    matrix = np.eye(6)
    if leakage == 0.0:
        return matrix
    for j in range(6):
        weights = np.abs(rng.normal(0.0, 1.0, 6))
        same_kind = [i for i in range(6) if (i < 3) == (j < 3)]
        weights[same_kind] *= 2.0
        weights[j] = 0.0
        signs = rng.choice((-1.0, 1.0), 6)
        column = weights * signs
        matrix[:, j] += leakage * column / float(np.linalg.norm(column))
    return matrix


class MotorModel:
    """The delay-hold-deflect-leak-noise-lag chain of one person (see the module docstring)."""

    def __init__(self, params: MotorParams, control_rate_hz: float, rng: np.random.Generator) -> None:
        if not (math.isfinite(control_rate_hz) and control_rate_hz > 0):
            raise ValueError(f"control_rate_hz must be positive, got {control_rate_hz}")
        self.params = params
        self.dt_s = 1.0 / control_rate_hz
        self.delay_ticks = round(params.reaction_delay_s * control_rate_hz)
        tau = params.lag_time_constant_s
        self.lag_coefficient = math.exp(-self.dt_s / tau) if tau > 0 else 0.0  # a of the lag
        self.rng = rng
        self.leak = leakage_matrix(params.leakage, rng)  # (6, 6), fixed for the person
        self._seen: deque[Array] = deque(maxlen=self.delay_ticks + 1)
        self.reset()

    def reset(self) -> None:
        """Hands off, nothing seen yet (episode start)."""
        self._seen.clear()
        self._release()

    def _release(self) -> None:
        self.output = np.zeros(6)  # (6,) y, the device deflection
        self.held_direction: Array | None = None  # (6,) unit vector of the held correction
        self.held_speed = 0.0
        self.held_deflection = 0.0
        self._since_ticks = 0
        self._interval_ticks = 0
        self.n_corrections = 0

    def perceived(self) -> Array:
        """(6,) the intended motion ``delay_ticks`` ago (what the person acts on now)."""
        return self._seen[0] if self._seen else np.zeros(6)

    def step(self, intent_twist: npt.ArrayLike, gain: float, active: bool) -> Array:
        """(6,) deflection this tick for the (6,) intended twist seen now, the adaptation gain."""
        twist = np.asarray(intent_twist, dtype=np.float64)
        if twist.shape != (6,) or not np.isfinite(twist).all():
            raise ValueError(f"intent twist must be 6 finite values, got {twist!r}")
        self._seen.append(twist)
        if not active:
            if self.held_direction is not None or self.output.any():
                self._release()
            return self.output.copy()
        target = self.perceived()
        self._since_ticks += 1
        if self._due(target):
            self._correct(target)
        command = self._command(gain)
        a = self.lag_coefficient
        self.output = np.clip(a * self.output + (1.0 - a) * command, -1.0, 1.0)
        return self.output.copy()

    # ------------------------------------------------------------------ internals

    def _due(self, target: Array) -> bool:
        if self.held_direction is None:
            return True
        if self._since_ticks >= self._interval_ticks:
            return True
        refractory = self._since_ticks >= round(self.params.refractory_s / self.dt_s)
        norm = float(np.linalg.norm(target))
        if not refractory or norm < 1e-9:
            return False
        cosine = float(np.dot(target / norm, self.held_direction))
        return math.acos(max(-1.0, min(1.0, cosine))) > self.params.event_angle_rad

    def _correct(self, target: Array) -> None:
        p = self.params
        norm = float(np.linalg.norm(target))
        self.held_direction = target / norm if norm > 1e-9 else np.zeros(6)
        self.held_speed = min(norm, 1.0)
        chosen = (
            self.rng.normal(p.preferred_deflection, p.deflection_sd)
            if p.deflection_sd
            else p.preferred_deflection
        )
        self.held_deflection = float(np.clip(chosen, _MIN_DEFLECTION, 1.0))
        mean_ticks = p.correction_interval_s / self.dt_s
        drawn = self.rng.gamma(_INTERVAL_SHAPE, mean_ticks / _INTERVAL_SHAPE) if mean_ticks > 0 else 0.0
        self._interval_ticks = max(1, round(drawn))
        self._since_ticks = 0
        self.n_corrections += 1

    def _command(self, gain: float) -> Array:
        assert self.held_direction is not None
        u = self.held_direction * (self.held_deflection * self.held_speed * gain)  # (6,)
        u = dominant_groups(u, self.params.max_groups)
        u = self.leak @ u
        k = self.params.noise_coefficient
        if k > 0:
            u = u + k * np.abs(u) * self.rng.normal(0.0, 1.0, 6)
        return np.asarray(u, dtype=np.float64)


def dominant_groups(twist: Array, max_groups: int) -> Array:
    """``twist`` with every DoF group but the ``max_groups`` largest zeroed (axis dominance)."""
    magnitude = np.array([np.linalg.norm(twist[list(g)]) for g in GROUPS])
    keep = np.argsort(-magnitude, kind="stable")[:max_groups]
    out = np.zeros(6)
    for index in keep:
        idx = list(GROUPS[index])
        out[idx] = twist[idx]
    return out
