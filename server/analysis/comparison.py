"""Bayes factors between methods on the per-episode metrics, as in the paper's Table II.

For each metric, the reference method (BlenDAgger when present) is compared with every other
method (A = reference, B = other) by three Bayes factors:

* ``anova``: the JZS repeated-measures ANOVA BF for the method effect
  (``anova_bf.rm_anova_jzs_bf10``, the model of the paper's ``anovaBF``): episodes of A and B,
  method and round fixed, task (or participant) random; ``y ~ method + round + block`` against
  ``y ~ round + block``. This is the BF the report reads.
* ``bic``: its BIC approximation (``bayes.rm_anova_bf10``), a cross-check.
* ``paired``: the JZS paired t-test BF on matched units. Episodes are matched on
  (task, round, episode seed) when at least two such units exist in both methods (the runner
  gives both methods the same collection seeds, so the same initial scenes); otherwise on
  (task, round) cell means. Which one was used is recorded.

Intervention timing is compared on the first collection round only (the paper: policies fail
differently after fine-tuning). Episodes whose metric is nan (e.g. no interventions) are left out.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from server.analysis.anova_bf import rm_anova_jzs_bf10
from server.analysis.bayes import interpret, paired_bf10, rm_anova_bf10
from server.analysis.episode_metrics import EpisodeMetrics
from server.analysis.exceptions import AnalysisError
from server.analysis.interventions import mean_sd
from server.analysis.results import METRICS, ExperimentResults, first_round, method_order, metric_value


class Comparison(NamedTuple):
    metric: str
    method_a: str
    method_b: str
    mean_a: float
    mean_b: float
    sd_a: float  # sample SD over episodes (nan below 2)
    sd_b: float
    n_a: int
    n_b: int
    anova_bf10: float  # JZS RM-ANOVA; nan when not computable
    bic_bf10: float  # its BIC approximation
    paired_bf10: float
    pairing: str  # "seed", "cell" or why none
    interpretation: str  # of the ANOVA BF (the paper's analysis), else of the paired BF


class _Row(NamedTuple):
    method: str
    round: int
    block: str  # task or participant
    seed: int | None
    value: float


def _values(episodes: list[EpisodeMetrics], metric: str, block: str) -> list[_Row]:
    rows = []
    for e in episodes:
        value = metric_value(e, metric)
        if math.isfinite(value):
            unit = e.participant if block == "participant" and e.participant is not None else e.task
            rows.append(_Row(e.method, e.round or 0, unit, e.seed, value))
    return rows


def _paired(rows_a: list[_Row], rows_b: list[_Row]) -> tuple[float, str]:
    by_seed_a = {(r.block, r.round, r.seed): r.value for r in rows_a if r.seed is not None}
    by_seed_b = {(r.block, r.round, r.seed): r.value for r in rows_b if r.seed is not None}
    common = sorted(set(by_seed_a) & set(by_seed_b), key=str)
    pairing = "seed"
    if len(common) >= 2:
        x = [by_seed_a[k] for k in common]
        y = [by_seed_b[k] for k in common]
    else:
        pairing = "cell"
        cells_a: dict[tuple[str, int], list[float]] = defaultdict(list)
        cells_b: dict[tuple[str, int], list[float]] = defaultdict(list)
        for r in rows_a:
            cells_a[(r.block, r.round)].append(r.value)
        for r in rows_b:
            cells_b[(r.block, r.round)].append(r.value)
        keys = sorted(set(cells_a) & set(cells_b), key=str)
        x = [float(np.mean(cells_a[k])) for k in keys]
        y = [float(np.mean(cells_b[k])) for k in keys]
    try:
        return paired_bf10(x, y).bf10, f"{pairing} (n={len(x)})"
    except AnalysisError:  # too few pairs, or differences without variance
        return math.nan, f"none (n={len(x)})"


def _method_bfs(rows: list[_Row]) -> tuple[float, float]:
    """(JZS, BIC) RM-ANOVA BF10 of the method effect; nan where the data cannot give one."""
    args = (
        [r.value for r in rows],
        [r.method for r in rows],
        [r.round for r in rows],
        [r.block for r in rows],
    )
    out = []
    for bf in (rm_anova_jzs_bf10, rm_anova_bf10):
        try:
            out.append(bf(*args))
        except AnalysisError:
            out.append(math.nan)
    return out[0], out[1]


def compare(
    results: ExperimentResults,
    block: str = "task",
    reference: str | None = None,
    metrics: Sequence[str] | None = None,
) -> list[Comparison]:
    """Each metric (default: all of ``METRICS``): ``reference`` (default BlenDAgger, else the
    first method) against each other method, over collection episodes."""
    if block not in ("task", "participant"):
        raise AnalysisError(f"block must be 'task' or 'participant', got {block!r}")
    collections = results.collections()
    methods = sorted({e.method for e in collections}, key=method_order)
    if not methods:
        return []
    base = reference if reference is not None else methods[0]
    if base not in methods:
        raise AnalysisError(
            f"reference method {base!r} has no collection episodes; methods: {', '.join(methods)}"
        )
    chosen = list(METRICS) if metrics is None else list(metrics)
    unknown = [m for m in chosen if m not in METRICS]
    if unknown:
        raise AnalysisError(f"unknown metrics {unknown}; valid: {', '.join(METRICS)}")
    out = []
    for metric in chosen:
        episodes = collections
        if METRICS[metric][1] == "round1":
            start = first_round(collections)
            episodes = [e for e in collections if e.round == start]
        for other in (m for m in methods if m != base):
            rows = _values([e for e in episodes if e.method in (base, other)], metric, block)
            rows_a = [r for r in rows if r.method == base]
            rows_b = [r for r in rows if r.method == other]
            anova, bic = _method_bfs(rows)
            paired, pairing = _paired(rows_a, rows_b)
            summary_a = mean_sd([r.value for r in rows_a])
            summary_b = mean_sd([r.value for r in rows_b])
            shown = anova if math.isfinite(anova) else paired
            out.append(
                Comparison(
                    metric,
                    base,
                    other,
                    summary_a.mean,
                    summary_b.mean,
                    summary_a.sd,
                    summary_b.sd,
                    len(rows_a),
                    len(rows_b),
                    anova,
                    bic,
                    paired,
                    pairing,
                    interpret(shown),
                )
            )
    return out
