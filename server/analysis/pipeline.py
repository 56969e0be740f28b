"""From episode folders to ``ExperimentResults``: what ``blendagger analyze`` runs.

Each collection episode of round r of a method is measured against that method's training data
for round r: the task's base demonstrations plus the interventions recorded in the same method's
collection episodes of rounds < r (DAgger aggregation, one lineage per method). Episodes with no
``round`` count as round 1 (measured against the demos alone). Evaluation episodes contribute
success and the highest subtask; demonstrations only feed the training data.

Only the joint-angle observation is kept in memory (camera frames are not even decoded).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

from server.analysis.episode_metrics import (
    EpisodeMetrics,
    MetricsConfig,
    TrainingData,
    compute_episode_metrics,
    method_of,
    round_of,
    summary_metrics,
)
from server.analysis.exceptions import AnalysisError
from server.analysis.results import ExperimentResults
from server.analysis.training_curves import find_loss_logs
from server.core.episode_format import EPISODE_SUFFIX, Episode, EpisodeFormatError, EpisodeSource
from server.core.episode_reader import read_episode, read_header_footer


class Analysis(NamedTuple):
    results: ExperimentResults
    example: Episode | None  # a collection episode to plot alpha for
    warnings: tuple[str, ...]


class Loaded(NamedTuple):
    episodes: list[Episode]  # demonstrations and collection episodes (joint observation only)
    evaluations: list[EpisodeMetrics]  # evaluation rollouts, from header and footer only


def _light(episode: Episode, joint_key: str) -> Episode:
    observation = {k: v for k, v in episode.observation.items() if k == joint_key}
    return replace(episode, observation=observation)


def load_episodes(directories: Iterable[Path], joint_key: str) -> Loaded:
    """Every episode under the folders (recursively; an id seen twice is read once). Evaluation
    rollouts are summarised from their header and footer without reading their ticks."""
    seen: set[str] = set()
    loaded = Loaded([], [])
    for directory in directories:
        if not directory.is_dir():
            raise AnalysisError(f"not a folder: {directory}")
        for path in sorted(directory.rglob(f"*{EPISODE_SUFFIX}")):
            try:
                header, footer = read_header_footer(path)
            except EpisodeFormatError as exc:
                raise AnalysisError(f"unreadable episode {path}: {exc}") from exc
            if header.episode_id in seen:
                continue
            seen.add(header.episode_id)
            if header.source is EpisodeSource.EVALUATION:
                loaded.evaluations.append(summary_metrics(header, footer))
            else:
                loaded.episodes.append(_light(read_episode(path, images=False), joint_key))
    return loaded


def analyze_episodes(
    episodes: list[Episode], evaluations: Iterable[EpisodeMetrics] = (), config: MetricsConfig | None = None
) -> Analysis:
    """Metrics of every collection episode, with per-lineage training data, plus the given
    evaluation summaries (full evaluation ``Episode``s in ``episodes`` are summarised too)."""
    cfg = config or MetricsConfig()
    warnings: list[str] = []
    demos: dict[str, list[Episode]] = defaultdict(list)
    collections: dict[tuple[str, str], list[Episode]] = defaultdict(list)
    evaluation_episodes: list[Episode] = []
    for episode in episodes:
        header = episode.header
        if header.source is EpisodeSource.DEMO:
            demos[header.task].append(episode)
        elif header.source is EpisodeSource.COLLECTION:
            if episode.footer is not None and episode.footer.reason == "discarded":
                continue
            collections[(header.task, method_of(header))].append(episode)
        else:
            evaluation_episodes.append(episode)
    metrics: list[EpisodeMetrics] = []
    for (task, method), lineage in sorted(collections.items()):
        if not demos.get(task):
            warnings.append(f"task {task!r}: no demonstrations found, so no state/trajectory distances")
        cache: dict[int, TrainingData | None] = {}
        for episode in sorted(lineage, key=lambda e: (round_of(e.header) or 1, e.header.episode_id)):
            round_ = round_of(episode.header) or 1
            if round_ not in cache:
                earlier = [e for e in lineage if (round_of(e.header) or 1) < round_]
                try:
                    cache[round_] = (
                        TrainingData.from_episodes(demos[task], earlier, cfg.joint_key, cfg.state)
                        if demos.get(task)
                        else None
                    )
                except AnalysisError as exc:
                    warnings.append(f"task {task!r}, {method}, round {round_}: {exc}")
                    cache[round_] = None
            metrics.append(compute_episode_metrics(episode, cache[round_], cfg))
    metrics += [compute_episode_metrics(e, None, cfg) for e in evaluation_episodes]
    metrics += list(evaluations)
    example = _pick_example([e for lineage in collections.values() for e in lineage])
    return Analysis(ExperimentResults(tuple(metrics)), example, tuple(warnings))


def _pick_example(collections: list[Episode]) -> Episode | None:
    """The BlenDAgger collection episode with the most interventions (else any method's)."""
    if not collections:
        return None
    preferred = [e for e in collections if method_of(e.header) == "blendagger"] or collections
    return max(preferred, key=lambda e: (int(e.any_intervening.sum()), e.header.episode_id))


class Written(NamedTuple):
    report: Path  # report.md
    analysis: Analysis


def analyze_folders(
    episodes: Path,
    out: Path,
    training: Sequence[Path] = (),
    *,
    config: MetricsConfig | None = None,
    extra_results: Sequence[Path] = (),
    block: str = "task",
    reference: str | None = None,
    notes: dict[str, str] | None = None,
    checkpoints: Sequence[Path] = (),
) -> Written:
    """Everything ``blendagger analyze`` does, for callers such as the experiment runner: load the
    folders (and results.json files with more records, e.g. evaluation summaries), compute the
    metrics, write ``out/report.md``, the figures and ``out/results.json``. The loss curves of
    ``checkpoints`` and of every checkpoint found under the folders (``losses.csv``) are plotted."""
    from server.analysis.report import render_report  # matplotlib only when writing

    cfg = config or MetricsConfig()
    loaded = load_episodes([episodes, *training], cfg.joint_key)
    seen = {e.header.episode_id for e in loaded.episodes} | {e.episode_id for e in loaded.evaluations}
    extra = []
    for path in extra_results:  # records of episodes read from the folders are not repeated
        for record in ExperimentResults.from_json(path).episodes:
            if record.episode_id not in seen:
                seen.add(record.episode_id)
                extra.append(record)
    if not loaded.episodes and not loaded.evaluations and not extra:
        raise AnalysisError(f"no episodes under {episodes}")
    analysis = analyze_episodes(loaded.episodes, [*loaded.evaluations, *extra], cfg)
    results = ExperimentResults(analysis.results.episodes, dict(notes or {}))
    loss_logs = find_loss_logs([episodes, *training, *checkpoints])
    report = render_report(results, out, analysis.example, block, reference, loss_logs)
    return Written(report, analysis._replace(results=results))
