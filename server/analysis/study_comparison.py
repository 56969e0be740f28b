"""The user study's comparisons between methods, at participant level, as the paper analysed them.

For a measure and two methods A (the reference, BlenDAgger when present) and B:

1. Cell means per (participant, method, policy): a trial measure averages the set's trials, a
   questionnaire score is one value per set.
2. ``anova_bf10``: the JZS RM-ANOVA Bayes factor for the method effect (the paper's anovaBF
   model): ``y ~ method + policy + participant`` against ``y ~ policy + participant``, method
   and policy (the paper's "round": base or fine-tuned policy) fixed, participant random.
3. The paired differences: per participant, the mean over the policies both methods have of
   A - B. Shapiro-Wilk tests them for normality; below ``normality_p`` they count as skewed and
   the rank-based signed-rank BF (van Doorn et al. 2020, ``signed_rank_bf``) is the one read, as
   the paper did for intervention steps (Shapiro-Wilk p = .001). Otherwise the RM-ANOVA BF is
   read (the paired JZS t-test BF where the ANOVA cannot be computed).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy import stats

from server.analysis.anova_bf import rm_anova_jzs_bf10
from server.analysis.bayes import interpret, paired_bf10
from server.analysis.exceptions import AnalysisError
from server.analysis.interventions import MeanSd, mean_sd
from server.analysis.signed_rank_bf import SignedRankConfig, signed_rank_bf10
from server.analysis.study_pipeline import Observation


@dataclass(frozen=True)
class StudyComparisonConfig:
    normality_p: float = 0.05  # Shapiro-Wilk p below this: the differences are skewed
    signed_rank: SignedRankConfig = field(default_factory=SignedRankConfig)
    seed: int = 0  # of the RM-ANOVA BF's importance sampler

    def __post_init__(self) -> None:
        if not 0.0 < self.normality_p < 1.0:
            raise AnalysisError(f"normality_p must be in (0, 1), got {self.normality_p}")


class MeasureComparison(NamedTuple):
    measure: str
    method_a: str
    method_b: str
    a: MeanSd  # over participants' means
    b: MeanSd
    n_participants: int  # with both methods (the paired differences)
    anova_bf10: float  # participant random; nan when not computable
    paired_bf10: float  # JZS paired t test on the differences
    shapiro_w: float
    shapiro_p: float  # nan below 3 differences or without variance
    skewed: bool
    signed_rank_bf10: float  # nan unless skewed
    bf10: float  # the one read
    test: str  # which: "RM-ANOVA", "signed rank", "paired t" or "none"
    interpretation: str


def cell_means(observations: Iterable[Observation], measure: str) -> dict[tuple[str, str, str], float]:
    """(participant, method, policy) -> the mean of the measure's values in that cell."""
    values: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    for o in observations:
        if o.measure == measure and math.isfinite(o.value):
            values[(o.participant, o.method, o.policy)].append(o.value)
    return {key: float(np.mean(v)) for key, v in values.items()}


def paired_differences(cells: dict[tuple[str, str, str], float], a: str, b: str) -> dict[str, float]:
    """participant -> mean over the policies both methods have of (A - B)."""
    by_participant: dict[str, list[float]] = defaultdict(list)
    for (participant, method, policy), value in cells.items():
        if method == a and (participant, b, policy) in cells:
            by_participant[participant].append(value - cells[(participant, b, policy)])
    return {p: float(np.mean(d)) for p, d in sorted(by_participant.items())}


def _participant_means(cells: dict[tuple[str, str, str], float], method: str) -> MeanSd:
    per: dict[str, list[float]] = defaultdict(list)
    for (participant, m, _), value in cells.items():
        if m == method:
            per[participant].append(value)
    return mean_sd([float(np.mean(v)) for v in per.values()])


def _anova(cells: dict[tuple[str, str, str], float], a: str, b: str, seed: int) -> float:
    keys = [k for k in sorted(cells) if k[1] in (a, b)]
    try:
        return rm_anova_jzs_bf10(
            [cells[k] for k in keys], [k[1] for k in keys], [k[2] for k in keys], [k[0] for k in keys], seed
        )
    except AnalysisError:  # too few cells, one method only, no variance
        return math.nan


def _shapiro(differences: Sequence[float]) -> tuple[float, float]:
    data = np.asarray(differences, dtype=np.float64)
    if data.size < 3 or float(np.ptp(data)) == 0.0:
        return math.nan, math.nan
    result = stats.shapiro(data)
    return float(result.statistic), float(result.pvalue)


def compare_measure(
    observations: Sequence[Observation],
    measure: str,
    method_a: str,
    method_b: str,
    config: StudyComparisonConfig | None = None,
) -> MeasureComparison:
    """A against B on one measure (see the module docstring)."""
    cfg = config or StudyComparisonConfig()
    cells = cell_means(observations, measure)
    differences = paired_differences(cells, method_a, method_b)
    diffs = list(differences.values())
    anova = _anova(cells, method_a, method_b, cfg.seed)
    try:
        paired = paired_bf10(diffs, [0.0] * len(diffs)).bf10
    except AnalysisError:
        paired = math.nan
    w, p = _shapiro(diffs)
    skewed = math.isfinite(p) and p < cfg.normality_p
    rank = math.nan
    if skewed:
        try:
            rank = signed_rank_bf10(diffs, None, cfg.signed_rank).bf10
        except AnalysisError:
            rank = math.nan
    if skewed and math.isfinite(rank):
        bf, test = rank, "signed rank"
    elif math.isfinite(anova):
        bf, test = anova, "RM-ANOVA"
    elif math.isfinite(paired):
        bf, test = paired, "paired t"
    else:
        bf, test = math.nan, "none"
    return MeasureComparison(
        measure,
        method_a,
        method_b,
        _participant_means(cells, method_a),
        _participant_means(cells, method_b),
        len(diffs),
        anova,
        paired,
        w,
        p,
        skewed,
        rank,
        bf,
        test,
        interpret(bf),
    )


def compare_study(
    observations: Sequence[Observation],
    measures: Sequence[str],
    reference: str,
    others: Sequence[str],
    config: StudyComparisonConfig | None = None,
) -> list[MeasureComparison]:
    """Every measure: the reference method against each other method."""
    return [compare_measure(observations, m, reference, other, config) for m in measures for other in others]
