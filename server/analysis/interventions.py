"""Intervention segmentation and the per-intervention metrics of the paper's "Analysis Metrics".

Pure functions over arrays; ticks are indices from the start of the episode (tick 0 = first
recorded tick). Definitions, where the paper leaves room:

* **Intervention step**: a tick with M_t > 0 in at least one DoF group (the recorder's
  ``intervening`` flag: M_j > 0 after the deadzone). **Intervention**: a maximal run of
  consecutive intervention steps, as ``Intervention(start, stop)`` with ``stop`` exclusive.
* **Action discontinuity** of the executed action a_t: d_t = ||a_t - a_{t-1}||_2, taken across
  each control transition. At the *first* step s of an intervention, d_s pairs the first
  intervention step with the autonomous step before it. At the *last* step e-1, the value is
  d_e = ||a_e - a_{e-1}||, which pairs the last intervention step with the first autonomous step
  after it (the moment control is handed back; d_{e-1} would lie inside the intervention). A
  transition that has no neighbour (intervention starting at tick 0, or running to the last
  tick) has no value and is left out. By default only the arm's 6 dims are used: the gripper is
  not blended by either method and its binary +-1 switch would swamp the measure.
* **Intervention timing**: the tick of each control transition from the episode start: the
  onset tick s and the release tick e (the first tick after the intervention).
* **Alpha during interventions**: alpha of the groups the operator controls (intervening)
  at intervention steps, pooled over ticks and groups (uncontrolled groups sit at alpha = 1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from server.analysis.exceptions import AnalysisError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

ARM_DIMS = (0, 1, 2, 3, 4, 5)  # x, y, z, roll, pitch, yaw of the normalised 7-dim action


class Intervention(NamedTuple):
    """A run of intervention steps: ticks ``start`` .. ``stop - 1``."""

    start: int
    stop: int  # exclusive

    @property
    def length(self) -> int:
        return self.stop - self.start


class MeanSd(NamedTuple):
    """A sample summary that can be pooled: count, mean and (population-corrected) SD."""

    n: int
    mean: float  # nan when n == 0
    sd: float  # sample SD (ddof = 1); nan when n < 2


def intervention_mask(intervening: npt.ArrayLike) -> BoolArray:
    """(T,) intervention steps from a (T,) or per-group (T, G) ``intervening`` array."""
    array = np.asarray(intervening, dtype=bool)
    if array.ndim == 2:
        return np.asarray(array.any(axis=1))
    if array.ndim != 1:
        raise AnalysisError(f"intervening must be (T,) or (T, G), got shape {array.shape}")
    return array


def segment_interventions(intervening: npt.ArrayLike) -> list[Intervention]:
    """Maximal runs of intervention steps, in time order."""
    mask = intervention_mask(intervening).astype(np.int8)
    edges = np.diff(np.concatenate([[0], mask, [0]]))  # (T + 1,)
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    return [Intervention(int(a), int(b)) for a, b in zip(starts, stops, strict=True)]


def step_norms(actions: npt.ArrayLike, dims: Sequence[int] = ARM_DIMS) -> FloatArray:
    """(T,) d_t = ||a_t - a_{t-1}||_2 over ``dims``; d_0 = nan (no previous action)."""
    array = np.asarray(actions, dtype=np.float64)
    if array.ndim != 2:
        raise AnalysisError(f"actions must be (T, A), got shape {array.shape}")
    selected = array[:, list(dims)]
    out = np.full(array.shape[0], np.nan)
    if array.shape[0] > 1:
        out[1:] = np.linalg.norm(np.diff(selected, axis=0), axis=1)
    return out


class Discontinuities(NamedTuple):
    """Action discontinuity at each intervention's start and end (nan where undefined)."""

    start: FloatArray  # (K,) d_s
    end: FloatArray  # (K,) d_e


def action_discontinuities(
    executed: npt.ArrayLike,
    interventions: Sequence[Intervention],
    dims: Sequence[int] = ARM_DIMS,
) -> Discontinuities:
    """Per intervention: ||a_s - a_{s-1}|| at onset and ||a_e - a_{e-1}|| at release."""
    norms = step_norms(executed, dims)  # (T,)
    n_ticks = norms.shape[0]
    start = np.array([norms[iv.start] if iv.start > 0 else np.nan for iv in interventions])
    end = np.array([norms[iv.stop] if iv.stop < n_ticks else np.nan for iv in interventions])
    return Discontinuities(start.astype(np.float64), end.astype(np.float64))


class Timing(NamedTuple):
    """Ticks of the control transitions from the episode start."""

    onset: tuple[int, ...]  # s of each intervention
    release: tuple[int, ...]  # e of each intervention that ends before the episode does


def intervention_timing(interventions: Sequence[Intervention], n_ticks: int) -> Timing:
    onset = tuple(iv.start for iv in interventions)
    release = tuple(iv.stop for iv in interventions if iv.stop < n_ticks)
    return Timing(onset, release)


def mean_sd(values: npt.ArrayLike) -> MeanSd:
    """Count, mean and sample SD of the finite values."""
    array = np.asarray(values, dtype=np.float64).ravel()
    array = array[np.isfinite(array)]
    n = int(array.size)
    mean = float(array.mean()) if n else math.nan
    sd = float(array.std(ddof=1)) if n > 1 else math.nan
    return MeanSd(n, mean, sd)


def pool_mean_sd(parts: Sequence[MeanSd]) -> MeanSd:
    """The summary of the union of samples summarised by ``parts`` (exact pooling)."""
    parts = [p for p in parts if p.n > 0]
    n = sum(p.n for p in parts)
    if n == 0:
        return MeanSd(0, math.nan, math.nan)
    mean = sum(p.n * p.mean for p in parts) / n
    if n < 2:
        return MeanSd(n, mean, math.nan)
    within = sum((p.n - 1) * p.sd**2 for p in parts if p.n > 1)
    between = sum(p.n * (p.mean - mean) ** 2 for p in parts)
    return MeanSd(n, mean, math.sqrt((within + between) / (n - 1)))


def alpha_during_interventions(alpha: npt.ArrayLike, intervening: npt.ArrayLike) -> MeanSd:
    """Alpha of the controlled groups at intervention steps: (T, G) alpha and (T, G) flags."""
    alpha_array = np.asarray(alpha, dtype=np.float64)
    flags = np.asarray(intervening, dtype=bool)
    if alpha_array.shape != flags.shape or alpha_array.ndim != 2:
        raise AnalysisError(
            f"alpha and intervening must both be (T, G), got {alpha_array.shape} and {flags.shape}"
        )
    return mean_sd(alpha_array[flags])


def collection_time_s(t_monotonic_s: npt.ArrayLike, control_rate_hz: float) -> float:
    """Episode duration [s]: span of the monotonic clock plus one control period (0 if empty)."""
    times = np.asarray(t_monotonic_s, dtype=np.float64)
    if control_rate_hz <= 0:
        raise AnalysisError(f"control_rate_hz must be positive, got {control_rate_hz}")
    if times.size == 0:
        return 0.0
    return float(times[-1] - times[0]) + 1.0 / control_rate_hz
