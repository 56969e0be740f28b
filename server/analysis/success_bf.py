"""Bayes factors on autonomous success between methods, from the evaluation rollouts.

The paper reads policy success from its figures (H1) and gives no Bayes factor for it; the
simulated study states every effect with one, whichever way it goes, so success gets two:

* per round, the **independent-binomial BF** of Gunel & Dickey (1974) with uniform Beta(1, 1)
  priors (``contingencyTableBF(..., sampleType = "indepMulti", priorConcentration = 1)`` of the
  BayesFactor R package; Jamil et al. 2017): H1 gives each method its own success probability,
  H0 one shared probability, both uniform. Closed form, so written here rather than pulled in:
  ``BF10 = B(k_a + 1, n_a - k_a + 1) B(k_b + 1, n_b - k_b + 1) / B(k + 1, n - k + 1)``.
* over all fine-tuned rounds, the **RM-ANOVA JZS BF** of the other metrics (``anova_bf``) on the
  0/1 outcome, method and round fixed, the evaluation start (its episode seed; the runner gives
  every checkpoint the same starts) random within a task, or the task when tasks are pooled.
  Treating a binary outcome as Gaussian is what anovaBF does with it (the paper's "task success
  during data collection", BF = 0.63); the binomial BFs do not assume it.

Round 0 (the base policy, shared by every lineage) is not compared. Where rollouts reach a
sub-task without the whole task (cupboard stowing's cpu runs never succeed), the same two BFs are
given for "reached sub-task 1 or more" (``outcome="subtask>=1"``), so a floor on success does not
hide a difference in progress.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

from scipy import special

from server.analysis.anova_bf import rm_anova_jzs_bf10
from server.analysis.bayes import interpret
from server.analysis.episode_metrics import EpisodeMetrics
from server.analysis.exceptions import AnalysisError
from server.analysis.results import ExperimentResults, method_order

OUTCOMES: dict[str, Callable[[EpisodeMetrics], bool]] = {
    "success": lambda e: bool(e.success),
    "subtask>=1": lambda e: bool(e.success) or (e.highest_subtask or 0) >= 1,
}


class SuccessComparison(NamedTuple):
    outcome: str  # a key of OUTCOMES
    method_a: str
    method_b: str
    round: int | None  # None: all fine-tuned rounds together
    successes_a: int
    rollouts_a: int
    successes_b: int
    rollouts_b: int
    bf10: float  # per round: independent-binomial; all rounds: RM-ANOVA JZS (nan if not computable)
    test: str  # "binomial" or "rm-anova"
    interpretation: str


def binomial_bf10(successes_a: int, n_a: int, successes_b: int, n_b: int) -> float:
    """Gunel-Dickey independent-binomial BF10 (uniform priors) that two success rates differ."""
    for k, n in ((successes_a, n_a), (successes_b, n_b)):
        if n < 1 or not 0 <= k <= n:
            raise AnalysisError(f"need 0 <= successes <= rollouts and rollouts >= 1, got {k}/{n}")
    k, n = successes_a + successes_b, n_a + n_b
    log_bf = (
        special.betaln(successes_a + 1, n_a - successes_a + 1)
        + special.betaln(successes_b + 1, n_b - successes_b + 1)
        - special.betaln(k + 1, n - k + 1)
    )
    return math.exp(log_bf)


def _count(rollouts: Sequence[EpisodeMetrics], reached: Reached) -> tuple[int, int]:
    return sum(reached(e) for e in rollouts), len(rollouts)


Reached = Callable[[EpisodeMetrics], bool]


def _anova(rollouts: Sequence[EpisodeMetrics], reached: Reached, pooled: bool) -> float:
    y = [float(reached(e)) for e in rollouts]
    block = [e.task if pooled else f"{e.task}:{e.seed}" for e in rollouts]
    try:
        return rm_anova_jzs_bf10(y, [e.method for e in rollouts], [e.round for e in rollouts], block)
    except AnalysisError:  # one round or no variance in the outcome
        return math.nan


def partial_progress(results: ExperimentResults) -> bool:
    """Whether some fine-tuned rollout reached a sub-task without succeeding."""
    tuned = (e for e in results.evaluations() if (e.round or 0) >= 1)
    return any(not e.success and (e.highest_subtask or 0) >= 1 for e in tuned)


def compare_success(
    results: ExperimentResults, reference: str | None = None, outcome: str = "success"
) -> list[SuccessComparison]:
    """``reference`` (default: BlenDAgger when evaluated, else the first method) against every
    other method on ``outcome`` (a key of ``OUTCOMES``): one row per fine-tuned round both have,
    then one over all of them."""
    if outcome not in OUTCOMES:
        raise AnalysisError(f"unknown outcome {outcome!r}; valid: {', '.join(OUTCOMES)}")
    reached = OUTCOMES[outcome]
    rollouts = [e for e in results.evaluations() if (e.round or 0) >= 1]
    methods = sorted({e.method for e in rollouts}, key=method_order)
    if len(methods) < 2:
        return []
    base = reference if reference in methods else methods[0]
    pooled = len({e.task for e in rollouts}) > 1
    out = []
    for other in (m for m in methods if m != base):
        pair = [e for e in rollouts if e.method in (base, other)]
        rounds_of = {m: {e.round for e in pair if e.method == m} for m in (base, other)}
        rounds = sorted(r for r in rounds_of[base] & rounds_of[other] if r is not None)
        pair = [e for e in pair if e.round in rounds]
        for round_ in [*rounds, None]:
            cell = [e for e in pair if round_ is None or e.round == round_]
            k_a, n_a = _count([e for e in cell if e.method == base], reached)
            k_b, n_b = _count([e for e in cell if e.method == other], reached)
            if round_ is None:
                bf, test = _anova(cell, reached, pooled), "rm-anova"
            else:
                bf, test = binomial_bf10(k_a, n_a, k_b, n_b), "binomial"
            row = (outcome, base, other, round_, k_a, n_a, k_b, n_b, bf, test, interpret(bf))
            out.append(SuccessComparison(*row))
    return out
