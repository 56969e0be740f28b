"""The paper's analysis metrics of one recorded episode (thin wrappers over ``Episode``).

Works the same on simulated and on real recordings: it reads only the episode format's columns
(``executed_action``, ``human_action``, ``alpha``, ``intervening``, ``magnitude``,
``t_monotonic_s``) and the joint-angle observation (``robot0_joint_pos`` by default, the
adapter's ``joint_position_key``).

Header metadata read here (all optional; the experiment runner, the lab and studies write them),
under the keys of ``server.core.episode_metadata`` and read with its ``read_int``/``read_str``, so
legacy lab episodes (``round_index``, ``operator``) are understood too:

* ``METHOD``: else the arbitration ``mode``; BlenDAgger with ``TRAINING_TARGET == "human"`` is
  ``human_action_targets`` (``episode_metadata.method_name``);
* ``ROUND``: collection episodes: the fine-tuning round the data is for, 1-based, collected
  with the previous round's policy; evaluation episodes: the round of the evaluated
  checkpoint, 0 = base policy;
* ``TRAINING_SEED``, ``PARTICIPANT`` (else the operator's label), ``LINEAGE``, ``STUDY_SET``
  and ``TRIAL``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from server.analysis.exceptions import AnalysisError
from server.analysis.frechet import closest_segment
from server.analysis.interventions import (
    ARM_DIMS,
    MeanSd,
    action_discontinuities,
    alpha_during_interventions,
    collection_time_s,
    intervention_timing,
    segment_interventions,
)
from server.analysis.responsiveness import DEFAULT_TOLERANCE, matching_ticks, response_latencies
from server.analysis.state_distance import StateDistanceConfig, StateIndex
from server.core import episode_metadata as meta
from server.core.episode_format import Episode, EpisodeFooter, EpisodeHeader, EpisodeSource

FloatArray = npt.NDArray[np.float64]

DEFAULT_JOINT_KEY = "robot0_joint_pos"
# The arbitration's default DoF groups (server.core.arbitration.DofGroups), by recorded group name.
_GROUP_INDICES = {"xy": (0, 1), "z": (2,), "rot": (3, 4, 5)}


@dataclass(frozen=True)
class MetricsConfig:
    joint_key: str = DEFAULT_JOINT_KEY  # observation key with joint angles [rad]
    state: StateDistanceConfig = field(default_factory=StateDistanceConfig)
    """kNN state distance to the training data."""
    response_tolerance: float = DEFAULT_TOLERANCE  # the 20% rule
    discontinuity_dims: tuple[int, ...] = ARM_DIMS  # action dims of the discontinuity norm

    def __post_init__(self) -> None:
        if not self.joint_key:
            raise AnalysisError("joint_key must name an observation key")
        if not 0.0 < self.response_tolerance < 1.0:
            raise AnalysisError(f"response_tolerance must be in (0, 1), got {self.response_tolerance}")


def method_of(header: EpisodeHeader) -> str:
    """The method an episode belongs to: metadata ``method``, else the mode (+ target ablation)."""
    explicit = meta.read_str(header.metadata, meta.METHOD)
    if explicit:
        return explicit
    return meta.method_name(header.mode, meta.read_str(header.metadata, meta.TRAINING_TARGET))


def round_of(header: EpisodeHeader) -> int | None:
    return meta.read_int(header.metadata, meta.ROUND)


def provenance_fields(header: EpisodeHeader) -> dict[str, Any]:
    """The ``EpisodeMetrics`` fields that come from the header's metadata."""
    data = header.metadata
    return {
        "method": method_of(header),
        "round": round_of(header),
        "training_seed": meta.read_int(data, meta.TRAINING_SEED),
        "participant": meta.read_str(data, meta.PARTICIPANT),
        "lineage": meta.read_str(data, meta.LINEAGE),
        "study_set": meta.read_int(data, meta.STUDY_SET),
        "trial": meta.read_int(data, meta.TRIAL),
    }


def joint_states(episode: Episode, key: str = DEFAULT_JOINT_KEY) -> FloatArray:
    """(T, J) joint angles of an episode."""
    if key not in episode.observation:
        keys = ", ".join(sorted(episode.observation)) or "none"
        raise AnalysisError(f"episode {episode.header.episode_id} has no observation {key!r}; keys: {keys}")
    return np.asarray(episode.observation[key], dtype=np.float64).reshape(episode.n_ticks, -1)


def controlled_dims(
    intervening: npt.ArrayLike, group_names: Sequence[str], action_dim: int
) -> npt.NDArray[np.bool_]:
    """(T, A) the action dims of the groups the operator controls at each tick."""
    flags = np.asarray(intervening, dtype=bool)  # (T, G)
    membership = np.zeros((len(group_names), action_dim), dtype=bool)  # (G, A)
    for row, name in enumerate(group_names):
        if name not in _GROUP_INDICES:
            valid = ", ".join(_GROUP_INDICES)
            raise AnalysisError(f"unknown DoF group {name!r}; the analysis knows {valid}")
        membership[row, list(_GROUP_INDICES[name])] = True
    return np.asarray((flags[:, :, None] & membership[None]).any(axis=1))


@dataclass(frozen=True)
class TrainingData:
    """What a policy was trained on, in joint space: whole demos plus earlier interventions."""

    trajectories: tuple[FloatArray, ...]  # each (L_k, J), contiguous in time
    config: StateDistanceConfig = field(default_factory=StateDistanceConfig)
    index: StateIndex = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.trajectories:
            raise AnalysisError("training data needs at least one trajectory")
        object.__setattr__(self, "index", StateIndex(np.concatenate(self.trajectories), self.config))

    @staticmethod
    def from_episodes(
        demos: Iterable[Episode],
        collections: Iterable[Episode] = (),
        joint_key: str = DEFAULT_JOINT_KEY,
        config: StateDistanceConfig | None = None,
    ) -> TrainingData:
        """Demos contribute every tick; collection episodes only their intervention runs."""
        parts = [joint_states(e, joint_key) for e in demos if e.n_ticks > 0]
        for episode in collections:
            joints = joint_states(episode, joint_key)
            parts += [
                joints[iv.start : iv.stop] for iv in segment_interventions(episode.columns["intervening"])
            ]
        return TrainingData(tuple(parts), config or StateDistanceConfig())


@dataclass(frozen=True)
class EpisodeMetrics:
    """Every per-episode metric; lists keep per-intervention values so groups can be pooled."""

    episode_id: str
    source: str
    task: str
    method: str
    round: int | None
    seed: int | None
    training_seed: int | None
    participant: str | None
    n_ticks: int
    collection_time_s: float
    success: bool | None
    highest_subtask: int | None
    intervention_steps: int = 0
    n_interventions: int = 0
    magnitude_total: float = 0.0  # sum over intervention steps and groups of M
    discontinuity_start: list[float | None] = field(default_factory=list)  # per intervention
    discontinuity_end: list[float | None] = field(default_factory=list)
    onset_ticks: list[int] = field(default_factory=list)
    release_ticks: list[int] = field(default_factory=list)
    response_latency_s: list[float | None] = field(default_factory=list)  # None: never reached
    alpha: tuple[int, float, float] = (0, math.nan, math.nan)  # MeanSd during interventions
    state_distance_mean: float = math.nan  # over all ticks
    ood_share: float = math.nan  # share of ticks above the training threshold
    trajectory_distance: list[float | None] = field(default_factory=list)  # per intervention
    lineage: str | None = None
    study_set: int | None = None  # a user study's trial set (index in the schedule)
    trial: int | None = None  # the trial within that set

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: nan (no value) becomes None, so the file is standard JSON."""
        values = asdict(self)
        values["alpha"] = [None if isinstance(v, float) and math.isnan(v) else v for v in self.alpha]
        for name in _NAN_FIELDS:
            if math.isnan(values[name]):
                values[name] = None
        return values

    @staticmethod
    def from_dict(data: dict[str, Any]) -> EpisodeMetrics:
        values = dict(data)
        n, mean, sd = values.get("alpha", (0, None, None))
        values["alpha"] = (int(n), math.nan if mean is None else mean, math.nan if sd is None else sd)
        for name in _NAN_FIELDS:
            if values.get(name) is None:
                values[name] = math.nan
        return EpisodeMetrics(**values)

    @property
    def alpha_summary(self) -> MeanSd:
        return MeanSd(int(self.alpha[0]), float(self.alpha[1]), float(self.alpha[2]))

    def mean_of(self, name: str) -> float:
        """Within-episode mean of a per-intervention list (nan when it holds no value)."""
        values = [v for v in getattr(self, name) if v is not None and math.isfinite(v)]
        return float(np.mean(values)) if values else math.nan


def summary_metrics(header: EpisodeHeader, footer: EpisodeFooter | None) -> EpisodeMetrics:
    """The metrics an evaluation rollout needs (success, highest subtask), from header and footer
    alone (``episode_reader.read_header_footer``): no ticks are read."""
    n_ticks = 0 if footer is None else footer.n_ticks
    return EpisodeMetrics(
        episode_id=header.episode_id,
        source=header.source.value,
        task=header.task,
        seed=header.seed,
        **provenance_fields(header),
        n_ticks=n_ticks,
        collection_time_s=n_ticks / header.control_rate_hz,
        success=None if footer is None else footer.success,
        highest_subtask=None if footer is None else footer.highest_subtask,
    )


_NAN_FIELDS = ("collection_time_s", "magnitude_total", "state_distance_mean", "ood_share")


def _optional(values: FloatArray) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in values]


def compute_episode_metrics(
    episode: Episode, training: TrainingData | None = None, config: MetricsConfig | None = None
) -> EpisodeMetrics:
    """All metrics of one episode; the distance metrics need ``training`` (else stay nan)."""
    cfg = config or MetricsConfig()
    header, columns = episode.header, episode.columns
    footer = episode.footer
    common: dict[str, Any] = {
        "episode_id": header.episode_id,
        "source": header.source.value,
        "task": header.task,
        "seed": header.seed,
        **provenance_fields(header),
        "n_ticks": episode.n_ticks,
        "collection_time_s": collection_time_s(columns["t_monotonic_s"], header.control_rate_hz),
        "success": None if footer is None else footer.success,
        "highest_subtask": None if footer is None else footer.highest_subtask,
    }
    if header.source is EpisodeSource.EVALUATION or episode.n_ticks == 0:
        return EpisodeMetrics(**common)
    intervening = np.asarray(columns["intervening"], dtype=bool)  # (T, G)
    interventions = segment_interventions(intervening)
    steps = intervening.any(axis=1)
    jumps = action_discontinuities(columns["executed_action"], interventions, cfg.discontinuity_dims)
    timing = intervention_timing(interventions, episode.n_ticks)
    controlled = controlled_dims(intervening, header.group_names, header.action_dim)
    matches = matching_ticks(
        columns["human_action"], columns["executed_action"], controlled, cfg.response_tolerance
    )
    latencies = response_latencies(matches, interventions, columns["t_monotonic_s"])
    metrics: dict[str, Any] = {
        "intervention_steps": int(steps.sum()),
        "n_interventions": len(interventions),
        "magnitude_total": float(np.asarray(columns["magnitude"])[steps].sum()),
        "discontinuity_start": _optional(jumps.start),
        "discontinuity_end": _optional(jumps.end),
        "onset_ticks": list(timing.onset),
        "release_ticks": list(timing.release),
        "response_latency_s": [lat.seconds for lat in latencies],
        "alpha": tuple(alpha_during_interventions(columns["alpha"], intervening)),
    }
    if training is not None:
        joints = joint_states(episode, cfg.joint_key)
        metrics["state_distance_mean"] = float(training.index.distances(joints).mean())
        metrics["ood_share"] = training.index.ood_share(joints)
        metrics["trajectory_distance"] = _optional(
            np.array(
                [
                    closest_segment(joints[iv.start : iv.stop], training.trajectories).distance
                    for iv in interventions
                ],
                dtype=np.float64,
            )
        )
    return EpisodeMetrics(**common, **metrics)
