"""The results structure the report renders: per-episode metrics plus their aggregations.

``ExperimentResults`` holds every episode's ``EpisodeMetrics`` (collection and evaluation alike)
and round-trips through JSON, so the experiment runner can write it and ``analyze`` can read it.
Success is aggregated per method, per round, per training seed (the success rate of that seed's
evaluation rollouts); seeds are summarised as mean +- SD (sample SD, ddof = 1; 0 seeds: nan).
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from server.analysis.episode_metrics import EpisodeMetrics
from server.analysis.exceptions import AnalysisError
from server.analysis.interventions import MeanSd, mean_sd, pool_mean_sd
from server.analysis.responsiveness import NeverReached, Responsiveness, median_responsiveness

RESULTS_VERSION = 1


@dataclass(frozen=True)
class ExperimentResults:
    episodes: tuple[EpisodeMetrics, ...] = ()
    notes: dict[str, str] = field(default_factory=dict)  # e.g. the command that produced it

    def collections(self) -> list[EpisodeMetrics]:
        return [e for e in self.episodes if e.source == "collection"]

    def evaluations(self) -> list[EpisodeMetrics]:
        return [e for e in self.episodes if e.source == "evaluation" and e.success is not None]

    def methods(self) -> list[str]:
        return sorted({e.method for e in self.episodes if e.source != "demo"}, key=method_order)

    def tasks(self) -> list[str]:
        return sorted({e.task for e in self.episodes})

    def for_task(self, task: str) -> ExperimentResults:
        return ExperimentResults(tuple(e for e in self.episodes if e.task == task), self.notes)

    def to_json(self, path: Path) -> None:
        payload = {
            "version": RESULTS_VERSION,
            "notes": self.notes,
            "episodes": [e.to_dict() for e in self.episodes],
        }
        path.write_text(json.dumps(payload, indent=1, allow_nan=False))

    @staticmethod
    def from_json(path: Path) -> ExperimentResults:
        payload = json.loads(path.read_text())
        if payload.get("version") != RESULTS_VERSION:
            raise AnalysisError(
                f"{path}: results version {payload.get('version')}, expected {RESULTS_VERSION}"
            )
        episodes = tuple(EpisodeMetrics.from_dict(e) for e in payload["episodes"])
        return ExperimentResults(episodes, dict(payload.get("notes", {})))


_ORDER = (  # the paper's ablation table order
    "blendagger",
    "hg_dagger",
    "without_uncertainty",
    "without_similarity",
    "without_magnitude",
    "only_uncertainty",
    "only_similarity",
    "only_magnitude",
    "fixed_alpha",
    "human_action_targets",
)


def method_order(method: str) -> tuple[int, str]:
    """The paper's order (BlenDAgger, HG-DAgger, the ablations), other methods after by name."""
    return (_ORDER.index(method) if method in _ORDER else len(_ORDER), method)


class SuccessCell(NamedTuple):
    """One method x round: success over training seeds and the highest-subtask shares."""

    per_seed: dict[int | None, float]  # training seed -> success rate of its rollouts
    summary: MeanSd  # over seeds
    n_rollouts: int
    highest_subtask_share: dict[int, float]  # subtask reached -> share of rollouts (pooled)


def success_table(results: ExperimentResults) -> dict[str, dict[int, SuccessCell]]:
    """method -> round -> SuccessCell, from the evaluation episodes."""
    grouped: dict[tuple[str, int], dict[int | None, list[EpisodeMetrics]]] = defaultdict(
        lambda: defaultdict(list)
    )
    for episode in results.evaluations():
        grouped[(episode.method, episode.round or 0)][episode.training_seed].append(episode)
    table: dict[str, dict[int, SuccessCell]] = defaultdict(dict)
    for (method, round_), by_seed in sorted(grouped.items()):
        rates = {seed: float(np.mean([bool(e.success) for e in eps])) for seed, eps in by_seed.items()}
        rollouts = [e for eps in by_seed.values() for e in eps]
        reached = Counter(e.highest_subtask if e.highest_subtask is not None else 0 for e in rollouts)
        shares = {k: v / len(rollouts) for k, v in sorted(reached.items())}
        table[method][round_] = SuccessCell(rates, mean_sd(list(rates.values())), len(rollouts), shares)
    return dict(table)


def responsiveness_by_method(
    results: ExperimentResults, never: NeverReached = NeverReached.SLOWEST
) -> dict[str, Responsiveness]:
    """Median onset-to-control latency over every intervention of each method's collections."""
    latencies: dict[str, list[float | None]] = defaultdict(list)
    for episode in results.collections():
        latencies[episode.method].extend(episode.response_latency_s)
    return {m: median_responsiveness(v, never) for m, v in latencies.items()}


def alpha_by_method(results: ExperimentResults) -> dict[str, MeanSd]:
    """Alpha of the controlled groups during interventions, pooled over a method's episodes."""
    parts: dict[str, list[MeanSd]] = defaultdict(list)
    for episode in results.collections():
        parts[episode.method].append(episode.alpha_summary)
    return {m: pool_mean_sd(p) for m, p in parts.items()}


def collection_summary(results: ExperimentResults, name: str) -> dict[str, MeanSd]:
    """Per method: mean +- SD over collection episodes of a scalar metric or list mean."""
    values: dict[str, list[float]] = defaultdict(list)
    for episode in results.collections():
        values[episode.method].append(metric_value(episode, name))
    return {m: mean_sd(v) for m, v in values.items()}


# Per-episode scalar of each compared metric; "round1" ones only use the first collection round.
METRICS: dict[str, tuple[str, str]] = {
    "discontinuity_start": ("Action discontinuity, intervention start", "list"),
    "discontinuity_end": ("Action discontinuity, intervention end", "list"),
    "ood_share": ("Highly OOD states visited (share)", "scalar"),
    "state_distance_mean": ("State distance to training data", "scalar"),
    "trajectory_distance": ("Trajectory distance to training data", "list"),
    "onset_ticks": ("Intervention timing, start (round 1, ticks)", "round1"),
    "release_ticks": ("Intervention timing, end (round 1, ticks)", "round1"),
    "intervention_steps": ("Intervention steps", "scalar"),
    "magnitude_total": ("Total intervention magnitude", "scalar"),
    "collection_time_s": ("Data-collection time (s)", "scalar"),
}


def metric_value(episode: EpisodeMetrics, name: str) -> float:
    """The within-episode value of metric ``name`` (nan when the episode has none)."""
    if name not in METRICS:
        raise AnalysisError(f"unknown metric {name!r}; valid: {', '.join(METRICS)}")
    kind = METRICS[name][1]
    if kind == "scalar":
        return float(getattr(episode, name))
    if kind == "round1":
        ticks = getattr(episode, name)
        return float(np.mean(ticks)) if ticks else math.nan
    return episode.mean_of(name)


def first_round(episodes: Iterable[EpisodeMetrics]) -> int | None:
    rounds = [e.round for e in episodes if e.round is not None]
    return min(rounds) if rounds else None
