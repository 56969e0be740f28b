"""Counterfactual replay: the arbitration re-run over an episode's recorded inputs, open-loop.

Every tick records the arbitration's inputs: the operator's command (``human_action``, and
``human_present``), the policy's action (``policy_action``, ``policy_available``) and its
confidence C (with the raw k-th-neighbour distance ``knn_distance`` and the bounds that normalised
it, where the episode has that column). :func:`replay_episode` feeds them, tick by tick, to
``server.core.arbitration.arbitrate`` itself (not a re-implementation) under another mode or
parameter set, and returns what alpha, the blended action and the discontinuity *would have
been on the same inputs*. It is **open-loop**: had the robot executed those actions it would have
moved differently, the operator would have reacted differently and the policy would have seen
other observations; the replay shows the arbitration's answer to what was recorded, no more.

Faithfulness: replayed under the recorded mode and parameters with C as recorded, alpha and the
blended action equal the recorded ones exactly (tested through the real control loop).

Choices:

* **Held ticks** (no policy action, the robot held): the arbitration did not run; the state is
  frozen, the recorded (held) action is kept and nobody intervenes, as in the control loop.
* **Gripper hold**: whether the operator held the gripper control is not a column; it is read
  back from the recorded blended gripper (it followed the human's value, which differed from the
  policy's, although the recorded mode did not force it). Where the recorded mode forced the
  human's gripper (teleop; HG-DAgger while intervening) it cannot be told and is taken as not held.
* **Groups**: the episode records its group names, not their indices; the replay's
  ``ArbitrationConfig.groups`` gives the indices and must have as many groups and action dims.
* **Confidence**: as recorded (:class:`RecordedConfidence`), or re-normalised from
  ``knn_distance``: :class:`LinearConfidence` (other bounds, e.g. :func:`linear_from_percentiles`
  of recorded distances) or :class:`LogisticConfidence` (a fitted mapping,
  :func:`fit_logistic`). A tick without a recorded distance keeps its recorded C, and the
  replay's ``note`` says how many did (an episode recorded before the column: all of them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Final

import numpy as np
import numpy.typing as npt

from server.analysis.exceptions import AnalysisError
from server.analysis.interventions import (
    ARM_DIMS,
    Discontinuities,
    action_discontinuities,
    segment_interventions,
)
from server.core.arbitration import (
    ArbitrationConfig,
    ArbitrationError,
    ArbitrationMode,
    ArbitrationState,
    DofGroups,
    Rule,
    arbitrate,
    mode_from_name,
)
from server.core.episode_format import Episode

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

OPEN_LOOP: Final = "open-loop"  # the label every replayed result carries
NO_DISTANCE_NOTE: Final = (
    "no knn_distance recorded (an episode from before the column, or a policy that reports no "
    "distance): C as recorded; re-normalising C needs episodes with the knn_distance column"
)


@dataclass(frozen=True)
class RecordedConfidence:
    """C exactly as recorded."""

    def describe(self) -> str:
        return "C as recorded"


@dataclass(frozen=True)
class LinearConfidence:
    """C = 1 - clip((d - low) / (high - low), 0, 1): the worker's normalisation with other bounds."""

    low: float  # distance mapped to C = 1
    high: float  # distance mapped to C = 0
    source: str = ""  # where the bounds came from (for the tables)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high)) or self.high <= self.low:
            raise AnalysisError(f"confidence bounds need low < high (finite), got {self.low}, {self.high}")

    def __call__(self, distance: FloatArray) -> FloatArray:
        out: FloatArray = 1.0 - np.clip((distance - self.low) / (self.high - self.low), 0.0, 1.0)
        return out

    def describe(self) -> str:
        text = f"C = 1 - clip((d - {self.low:.4g}) / ({self.high:.4g} - {self.low:.4g}))"
        return f"{text} ({self.source})" if self.source else text


@dataclass(frozen=True)
class LogisticConfidence:
    """C = 1 - P(intervening | d), P = 1 / (1 + exp(-(intercept + slope d))) (see :func:`fit_logistic`)."""

    intercept: float
    slope: float  # per unit distance
    source: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.intercept) and math.isfinite(self.slope)):
            raise AnalysisError("a logistic confidence mapping needs finite coefficients")

    def __call__(self, distance: FloatArray) -> FloatArray:
        z = self.intercept + self.slope * distance
        out: FloatArray = 0.5 - 0.5 * np.tanh(0.5 * z)  # 1 - sigmoid(z), overflow-free
        return out

    def describe(self) -> str:
        text = f"C = 1 - sigmoid({self.intercept:.4g} + {self.slope:.4g} d)"
        return f"{text} ({self.source})" if self.source else text


ConfidenceMapping = RecordedConfidence | LinearConfidence | LogisticConfidence


def recorded_distances(episodes: list[Episode], outside_interventions: bool = False) -> FloatArray:
    """The finite ``knn_distance`` of every policy tick of ``episodes`` (optionally outside interventions)."""
    parts = []
    for episode in episodes:
        d = episode.columns["knn_distance"]
        keep = episode.columns["policy_available"] & np.isfinite(d)
        if outside_interventions:
            keep &= ~episode.any_intervening
        parts.append(d[keep])
    return np.concatenate(parts) if parts else np.zeros(0)


def linear_from_percentiles(distances: FloatArray, low_pct: float, high_pct: float) -> LinearConfidence:
    """Bounds at the ``low_pct`` and ``high_pct`` percentiles (0-100) of ``distances``."""
    if not 0.0 <= low_pct < high_pct <= 100.0:
        raise AnalysisError(f"confidence percentiles need 0 <= LO < HI <= 100, got {low_pct} {high_pct}")
    if distances.size < 2:
        raise AnalysisError("re-normalising C by percentiles needs recorded knn_distance values; none found")
    low, high = (float(v) for v in np.percentile(distances, [low_pct, high_pct]))
    source = f"percentiles {low_pct:g}-{high_pct:g} of {distances.size} recorded distances"
    return LinearConfidence(low, max(high, low + 1e-9), source)


def fit_logistic(distance: FloatArray, intervening: BoolArray, iterations: int = 50) -> LogisticConfidence:
    """P(intervening | d) by maximum likelihood, so C = 1 - P is the measured chance of no takeover.

    Two parameters by Newton's method (iteratively reweighted least squares) on the standardised
    distance, with a small ridge so a perfectly separating distance still gives finite
    coefficients. Hand-written because scikit-learn/statsmodels are not dependencies and the fit
    is ten lines.
    """
    d = np.asarray(distance, dtype=np.float64)
    y = np.asarray(intervening, dtype=np.float64)
    keep = np.isfinite(d)
    d, y = d[keep], y[keep]
    if d.size < 2 or y.min(initial=1.0) == y.max(initial=0.0):
        raise AnalysisError(
            "a fitted confidence mapping needs recorded distances with and without interventions"
        )
    mean, sd = float(d.mean()), float(d.std()) or 1.0
    x = np.column_stack([np.ones_like(d), (d - mean) / sd])  # (N, 2)
    w = np.zeros(2)
    ridge = 1e-3 * np.eye(2)
    for _ in range(iterations):
        p = 0.5 + 0.5 * np.tanh(0.5 * (x @ w))
        hessian = (x * (p * (1.0 - p))[:, None]).T @ x + ridge
        step = np.linalg.solve(hessian, x.T @ (y - p) - ridge @ w)
        w = w + step
        if np.abs(step).max() < 1e-10:
            break
    slope = float(w[1] / sd)
    source = f"logistic fit of interventions on d over {d.size} ticks"
    return LogisticConfidence(float(w[0] - w[1] * mean / sd), slope, source)


@dataclass(frozen=True)
class ReplayedEpisode:
    """An episode's arbitration, replayed (or as recorded): per-tick arrays, labelled open-loop."""

    episode_id: str
    mode: str  # the mode's name (``recorded (<mode>)`` for the recording itself)
    confidence: FloatArray  # (T,) C used
    alpha: FloatArray  # (T, G)
    alpha_target: FloatArray  # (T, G)
    intervening: BoolArray  # (T, G) M_j > 0 after the (replay's) deadzone
    blended: FloatArray  # (T, A)
    human: FloatArray  # (T, A) the recorded command
    discontinuity: Discontinuities  # per intervention, of the blended action (arm dims)
    note: str = ""
    label: str = OPEN_LOOP

    @property
    def any_intervening(self) -> BoolArray:
        flags: BoolArray = self.intervening.any(axis=1)
        return flags


def replay_groups(episode: Episode, groups: DofGroups) -> DofGroups:
    """``groups`` with the episode's group names; an error if the episode's shape differs."""
    header = episode.header
    if header.action_dim != groups.action_dim or len(header.group_names) != groups.count:
        raise AnalysisError(
            f"episode {header.episode_id}: action_dim {header.action_dim} with groups "
            f"{list(header.group_names)} does not fit the replay's {groups.action_dim} dims and "
            f"{groups.count} groups {list(groups.names)}"
        )
    return replace(groups, names=tuple(header.group_names))


def replay_confidence(episode: Episode, mapping: ConfidenceMapping) -> tuple[FloatArray, str]:
    """(T,) C for the replay and a note (empty unless some ticks kept their recorded C)."""
    recorded = np.asarray(episode.columns["confidence"], dtype=np.float64)
    if isinstance(mapping, RecordedConfidence):
        return recorded.copy(), ""
    distance = np.asarray(episode.columns["knn_distance"], dtype=np.float64)
    policy = np.asarray(episode.columns["policy_available"], dtype=bool)
    known = np.isfinite(distance)
    out = np.where(known, mapping(np.where(known, distance, 0.0)), recorded)
    missing = int((policy & ~known).sum())
    if missing == int(policy.sum()) and missing:
        return out, NO_DISTANCE_NOTE
    note = (
        f"{missing} of {int(policy.sum())} policy ticks have no knn_distance: C as recorded there"
        if missing
        else ""
    )
    return out, note


def _gripper_held(episode: Episode, groups: DofGroups) -> BoolArray:
    """(T,) whether the operator held the gripper control, read back from the recorded action."""
    cols = episode.columns
    n = episode.n_ticks
    g = groups.gripper_index
    if g is None:
        return np.zeros(n, dtype=bool)
    try:
        rule = mode_from_name(episode.header.mode).rule
    except ArbitrationError:
        rule = Rule.BLEND
    forced = np.zeros(n, dtype=bool)
    if rule is Rule.HUMAN:
        forced[:] = True
    elif rule is Rule.GATE:
        forced = episode.any_intervening
    human, policy, blended = (
        cols["human_action"][:, g],
        cols["policy_action"][:, g],
        cols["blended_action"][:, g],
    )
    held: BoolArray = cols["human_present"] & ~forced & (blended == human) & (human != policy)
    return held


def replay_episode(
    episode: Episode,
    mode: ArbitrationMode,
    config: ArbitrationConfig,
    confidence: ConfidenceMapping | None = None,
) -> ReplayedEpisode:
    """The arbitration of ``episode`` re-run under ``mode`` and ``config`` (open-loop)."""
    mapping = confidence if confidence is not None else RecordedConfidence()
    config = replace(config, groups=replay_groups(episode, config.groups))
    cols = episode.columns
    c, note = replay_confidence(episode, mapping)
    gripper_held = _gripper_held(episode, config.groups)
    n, n_groups = episode.n_ticks, config.groups.count
    alpha = np.empty((n, n_groups))
    alpha_target = np.empty((n, n_groups))
    intervening = np.zeros((n, n_groups), dtype=bool)
    blended = np.array(cols["blended_action"], dtype=np.float64, copy=True)  # held ticks keep theirs
    state = ArbitrationState.initial(config.groups)
    for t in range(n):
        if not cols["policy_available"][t]:
            alpha[t] = alpha_target[t] = state.alpha
            continue
        human = cols["human_action"][t] if cols["human_present"][t] else None
        try:
            result = arbitrate(
                human,
                cols["policy_action"][t],
                float(c[t]),
                state,
                mode,
                config,
                human_gripper_active=bool(gripper_held[t]),
            )
        except ArbitrationError as exc:
            raise AnalysisError(f"episode {episode.header.episode_id} tick {t}: {exc}") from exc
        state = result.state
        alpha[t], alpha_target[t], intervening[t], blended[t] = (
            result.alpha,
            result.alpha_target,
            result.intervening,
            result.blended,
        )
    jumps = action_discontinuities(blended, segment_interventions(intervening), ARM_DIMS)
    human_actions = np.asarray(cols["human_action"], dtype=np.float64)
    return ReplayedEpisode(
        episode.header.episode_id,
        mode.name,
        c,
        alpha,
        alpha_target,
        intervening,
        blended,
        human_actions,
        jumps,
        note,
    )


def as_recorded(episode: Episode) -> ReplayedEpisode:
    """The recording itself in the replay's terms (the reference each replay is compared with)."""
    cols = episode.columns
    intervening = np.asarray(cols["intervening"], dtype=bool)
    blended = np.asarray(cols["blended_action"], dtype=np.float64)
    jumps = action_discontinuities(blended, segment_interventions(intervening), ARM_DIMS)
    return ReplayedEpisode(
        episode.header.episode_id,
        f"recorded ({episode.header.mode})",
        np.asarray(cols["confidence"], dtype=np.float64),
        np.asarray(cols["alpha"], dtype=np.float64),
        np.asarray(cols["alpha_target"], dtype=np.float64),
        intervening,
        blended,
        np.asarray(cols["human_action"], dtype=np.float64),
        jumps,
        label="recorded",
    )
