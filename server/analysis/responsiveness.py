"""Responsiveness: how fast the operator regains control at the onset of an intervention.

The paper: "the median time from the onset of an intervention to when the robot's executed
action is within 20% of the user's commanded action direction and speed". Made precise here:

* The *commanded* action h_t is the operator's ``human_action`` and the executed action e_t the
  ``executed_action``, both restricted to the translational and rotational dims of the DoF
  groups the operator controls at tick t (groups with ``intervening`` set). Dims of groups the
  operator leaves alone follow the policy by design and are not part of the command; the
  gripper belongs to no group and is never part of it.
* Tick t *matches* when, with tolerance tau = 0.2,
      direction: cos(e_t, h_t) >= 1 - tau        (i.e. the angle is at most ~36.9 degrees), and
      speed:     | |e_t| / |h_t| - 1 | <= tau    (executed speed within 20% of the commanded).
  A tick where the command over those dims is zero never matches.
* The latency of an intervention starting at tick s is t* - s in ticks (and
  t_monotonic[t*] - t_monotonic[s] in seconds), with t* the first matching tick in the
  intervention (0 when it matches at onset). An intervention with no matching tick *never
  reached* the command: its latency is ``None``.
* The median over interventions treats a never-reached intervention as slower than every
  reached one (right-censored at +inf): ``NeverReached.SLOWEST`` (default, conservative). The
  median is then +inf when half or more never reach the command. ``NeverReached.EXCLUDE``
  drops them instead. The count of never-reached interventions is always reported.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from server.analysis.exceptions import AnalysisError
from server.analysis.interventions import Intervention

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

DEFAULT_TOLERANCE = 0.2


class NeverReached(enum.Enum):
    """How the median treats interventions that never reach the commanded action."""

    SLOWEST = "slowest"  # count them as +inf (right-censored), the default
    EXCLUDE = "exclude"  # leave them out


def matching_ticks(
    human: npt.ArrayLike,
    executed: npt.ArrayLike,
    controlled: npt.ArrayLike,
    tolerance: float = DEFAULT_TOLERANCE,
) -> BoolArray:
    """(T,) whether e_t is within ``tolerance`` of h_t in direction and speed.

    human, executed: (T, A) actions; controlled: (T, A) bool, the dims that form the command.
    """
    h = np.asarray(human, dtype=np.float64)
    e = np.asarray(executed, dtype=np.float64)
    mask = np.asarray(controlled, dtype=bool)
    if h.shape != e.shape or h.shape != mask.shape or h.ndim != 2:
        raise AnalysisError(
            f"human, executed and controlled must share a (T, A) shape: {h.shape}, {e.shape}, {mask.shape}"
        )
    if not 0.0 < tolerance < 1.0:
        raise AnalysisError(f"tolerance must be in (0, 1), got {tolerance}")
    h, e = np.where(mask, h, 0.0), np.where(mask, e, 0.0)
    h_norm = np.linalg.norm(h, axis=1)  # (T,)
    e_norm = np.linalg.norm(e, axis=1)  # (T,)
    valid = (h_norm > 0) & (e_norm > 0)
    safe_h, safe_e = np.where(valid, h_norm, 1.0), np.where(valid, e_norm, 1.0)
    cosine = np.einsum("ta,ta->t", h, e) / (safe_h * safe_e)
    speed_error = np.abs(e_norm / safe_h - 1.0)
    return np.asarray(valid & (cosine >= 1.0 - tolerance) & (speed_error <= tolerance))


class Latency(NamedTuple):
    """Time from an intervention's onset to its first matching tick (None: never reached)."""

    ticks: int | None
    seconds: float | None


def response_latencies(
    matches: npt.ArrayLike,
    interventions: Sequence[Intervention],
    t_monotonic_s: npt.ArrayLike,
) -> list[Latency]:
    """Latency of each intervention given (T,) matching ticks and (T,) tick times [s]."""
    flags = np.asarray(matches, dtype=bool)
    times = np.asarray(t_monotonic_s, dtype=np.float64)
    if flags.shape != times.shape or flags.ndim != 1:
        raise AnalysisError(f"matches and t_monotonic_s must be (T,), got {flags.shape}, {times.shape}")
    out = []
    for iv in interventions:
        hits = np.flatnonzero(flags[iv.start : iv.stop])
        if hits.size == 0:
            out.append(Latency(None, None))
        else:
            first = iv.start + int(hits[0])
            out.append(Latency(first - iv.start, float(times[first] - times[iv.start])))
    return out


class Responsiveness(NamedTuple):
    median_s: float  # nan with no interventions; inf when SLOWEST and half or more never reach
    n_interventions: int
    n_never_reached: int


def median_responsiveness(
    latencies_s: Sequence[float | None], never: NeverReached = NeverReached.SLOWEST
) -> Responsiveness:
    """Median latency [s] over interventions, never-reached ones (None) handled by ``never``."""
    reached = [value for value in latencies_s if value is not None]
    n_never = len(latencies_s) - len(reached)
    if never is NeverReached.SLOWEST:
        values = np.array(reached + [math.inf] * n_never, dtype=np.float64)
    else:
        values = np.array(reached, dtype=np.float64)
    if values.size == 0:
        return Responsiveness(math.nan, len(latencies_s), n_never)
    ordered = np.sort(values)
    middle = values.size // 2
    # An even count takes the mean of the two middle values (inf if either is inf).
    median = float(ordered[middle]) if values.size % 2 else float(ordered[middle - 1] + ordered[middle]) / 2
    return Responsiveness(median, len(latencies_s), n_never)
