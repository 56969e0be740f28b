"""Adaptation within an intervention: push harder while the robot lags, ease off when it follows.

The person watches how much of their command the robot carries out. With ``h`` their device
command and ``e`` the executed action (both the arm's 6 dims), the robot's *following* is the
executed motion along the command relative to the command's size:

    following = (e . h) / |h|^2        (1: the robot does exactly what was asked)
    lag       = 1 - following

seen with the person's reaction delay (the observation from ``delay`` ticks ago). The gain
``g`` that multiplies the chosen deflection moves as

    lag >  tol:   g += up_rate * (lag - tol) * dt            (push harder)
    lag < -tol:   g += up_rate * (lag + tol) * dt            (the robot overshoots: ease off)
    otherwise:    g += down_rate * (1 - g) * dt              (it follows: relax back to 1)

clipped to [min_gain, max_gain], and restarts at 1 at every onset. This is McRuer's adjustment
rule for the human controller (McRuer & Jex 1967, "A review of quasi-linear pilot models",
IEEE Trans. HFE 8(3)): the operator adapts their gain to the controlled element so that the
open loop keeps its crossover; a robot that carries out only part of the command is a
controlled element with a lower gain, so the operator's gain rises, and falls again when the
element's gain is restored. In shared control the same "fighting the automation" increase of
grip force and input is reported by Abbink, Mulder & Boer (2012), "Haptic shared control:
smoothly shifting control authority?", Cogn. Tech. Work 14.

This is the one place where the method's effect enters the person's behaviour, as a person
would feel it (under HG-DAgger the robot follows exactly, so the gain stays at 1); the decision
to intervene and to let go (``decision.py``) never reads it.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import numpy.typing as npt

from robot_adapters.operator_model.person import AdaptationParams

_MIN_COMMAND = 0.02  # below this command norm there is no direction to follow


def following(command: npt.ArrayLike, executed: npt.ArrayLike) -> float | None:
    """(e . h) / |h|^2 over the arm's 6 dims; None when the command is too small to judge."""
    h = np.asarray(command, dtype=np.float64)[:6]
    e = np.asarray(executed, dtype=np.float64)[:6]
    norm_sq = float(h @ h)
    if norm_sq < _MIN_COMMAND**2:
        return None
    return float(e @ h) / norm_sq


class Adaptation:
    """The gain of one person within an intervention (see the module docstring)."""

    def __init__(self, params: AdaptationParams, control_rate_hz: float, delay_ticks: int) -> None:
        if control_rate_hz <= 0 or delay_ticks < 0:
            raise ValueError("control_rate_hz must be positive and delay_ticks >= 0")
        self.params = params
        self.dt_s = 1.0 / control_rate_hz
        self._seen: deque[float | None] = deque(maxlen=delay_ticks + 1)
        self.reset()

    def reset(self) -> None:
        """Onset of an intervention: gain 1, nothing seen yet."""
        self.gain = 1.0
        self._seen.clear()

    def update(self, command: npt.ArrayLike, executed: npt.ArrayLike) -> float:
        """Observe last tick's command and executed action; return the gain for this tick."""
        self._seen.append(following(command, executed))
        if len(self._seen) < (self._seen.maxlen or 1):
            return self.gain  # the first observation has not reached the person yet
        seen = self._seen[0]
        if seen is None:
            return self.gain
        p = self.params
        lag = 1.0 - min(max(seen, -1.0), 3.0)
        if lag > p.lag_tolerance:
            change = p.up_rate_per_s * (lag - p.lag_tolerance)
        elif lag < -p.lag_tolerance:
            change = p.up_rate_per_s * (lag + p.lag_tolerance)
        else:
            change = p.down_rate_per_s * (1.0 - self.gain)
        self.gain = float(np.clip(self.gain + change * self.dt_s, p.min_gain, p.max_gain))
        return self.gain
