"""Success Bayes factors: the binomial BF against numerical integration of its definition, its
invariants, and the rows ``compare_success`` builds from evaluation rollouts (and the report)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest
from scipy import integrate

from server.analysis.episode_metrics import EpisodeMetrics
from server.analysis.exceptions import AnalysisError
from server.analysis.report import render_report
from server.analysis.results import ExperimentResults
from server.analysis.success_bf import binomial_bf10, compare_success


def _integrated_bf10(k_a: int, n_a: int, k_b: int, n_b: int) -> float:
    """The definition: the likelihood averaged over uniform priors, H1 two rates, H0 one."""

    def likelihood(p: float, k: int, n: int) -> float:
        return float(p**k * (1 - p) ** (n - k))

    h1 = integrate.quad(lambda p: likelihood(p, k_a, n_a), 0, 1, epsabs=0, epsrel=1e-10)[0]
    h1 *= integrate.quad(lambda p: likelihood(p, k_b, n_b), 0, 1, epsabs=0, epsrel=1e-10)[0]
    h0 = integrate.quad(lambda p: likelihood(p, k_a + k_b, n_a + n_b), 0, 1, epsabs=0, epsrel=1e-10)[0]
    return h1 / h0


@pytest.mark.parametrize("counts", [(7, 20, 17, 20), (10, 20, 10, 20), (0, 5, 5, 5), (3, 12, 9, 30)])
def test_the_binomial_bf_is_its_integral(counts: tuple[int, int, int, int]) -> None:
    assert binomial_bf10(*counts) == pytest.approx(_integrated_bf10(*counts), rel=1e-6)


def test_the_binomial_bf_is_symmetric_and_grows_with_evidence() -> None:
    assert binomial_bf10(7, 20, 17, 20) == pytest.approx(binomial_bf10(17, 20, 7, 20))
    assert binomial_bf10(50, 100, 50, 100) < 1 / 3 < 3 < binomial_bf10(10, 100, 40, 100)
    assert binomial_bf10(5, 10, 5, 10) > binomial_bf10(50, 100, 50, 100)  # more data, more for H0
    for bad in [(3, 2, 1, 2), (-1, 2, 1, 2), (0, 0, 1, 2)]:
        with pytest.raises(AnalysisError, match="successes"):
            binomial_bf10(*bad)


def _rollout(method: str, round_: int, seed: int, success: bool, task: str = "lift") -> EpisodeMetrics:
    return EpisodeMetrics(
        episode_id=f"{task}-{method}-{round_}-{seed}",
        source="evaluation",
        task=task,
        method=method,
        round=round_,
        seed=seed,
        training_seed=0,
        participant=None,
        n_ticks=100,
        collection_time_s=3.3,
        success=success,
        highest_subtask=int(success),
    )


def _results(task: str = "lift") -> list[EpisodeMetrics]:
    """Base 10/10; BlenDAgger 9/10 then 10/10; HG-DAgger 3/10 then 2/10 on the same starts."""
    episodes = [_rollout("base", 0, s, True, task) for s in range(10)]
    for round_, (k_a, k_b) in {1: (9, 3), 2: (10, 2)}.items():
        episodes += [_rollout("blendagger", round_, s, s < k_a, task) for s in range(10)]
        episodes += [_rollout("hg_dagger", round_, s, s < k_b, task) for s in range(10)]
    return episodes


def test_rows_per_round_then_all_rounds_base_left_out() -> None:
    rows = compare_success(ExperimentResults(tuple(_results())))
    assert [(r.round, r.test) for r in rows] == [(1, "binomial"), (2, "binomial"), (None, "rm-anova")]
    assert all(r.method_a == "blendagger" and r.method_b == "hg_dagger" for r in rows)
    assert [(r.successes_a, r.rollouts_a, r.successes_b, r.rollouts_b) for r in rows] == [
        (9, 10, 3, 10),
        (10, 10, 2, 10),
        (19, 20, 5, 20),
    ]
    assert rows[0].bf10 == pytest.approx(binomial_bf10(9, 10, 3, 10))
    assert all(r.bf10 > 3 and r.interpretation == "evidence for an effect" for r in rows)


def test_the_reference_and_rounds_only_one_method_has() -> None:
    episodes = _results() + [_rollout("blendagger", 3, s, True) for s in range(10)]
    rows = compare_success(ExperimentResults(tuple(episodes)), reference="hg_dagger")
    assert {r.method_a for r in rows} == {"hg_dagger"} and [r.round for r in rows] == [1, 2, None]
    assert rows[-1].rollouts_b == 20  # round 3 has no HG-DAgger checkpoint: not compared
    only_one = [e for e in _results() if e.method != "hg_dagger"]
    assert compare_success(ExperimentResults(tuple(only_one))) == []


def test_identical_outcomes_give_no_anova_bf_but_binomial_ones() -> None:
    methods = ("blendagger", "hg_dagger")
    episodes = [_rollout(m, r, s, True) for m in methods for r in (1, 2) for s in range(5)]
    rows = compare_success(ExperimentResults(tuple(episodes)))
    assert math.isnan(rows[-1].bf10) and rows[-1].interpretation == "not computed"
    assert rows[0].bf10 == pytest.approx(11 / 36)  # B(6, 1)^2 / B(11, 1): 5/5 against 5/5


def test_the_report_has_a_success_table_per_task_and_pooled(tmp_path: Path) -> None:
    results = ExperimentResults(tuple(_results("lift") + _results("door")))
    report = render_report(results, tmp_path).read_text()
    assert report.count("### Success: Bayes factors between methods") == 3  # two tasks, pooled
    assert "| success | blendagger | hg_dagger | 2 | 10/10 | 2/10 |" in report
    assert "| success | blendagger | hg_dagger | all | 38/40 | 10/40 |" in report
    assert "subtask>=1 |" not in report  # every rollout that reached sub-task 1 succeeded


def test_progress_without_success_gets_its_own_rows(tmp_path: Path) -> None:
    """A floor on success: no checkpoint succeeds, but BlenDAgger's reach the first sub-task."""
    episodes = []
    for round_ in (1, 2):
        for s in range(10):
            for method, reached in (("blendagger", s < 8), ("hg_dagger", s < 2)):
                rollout = _rollout(method, round_, s, False)
                episodes.append(replace(rollout, highest_subtask=int(reached)))
    results = ExperimentResults(tuple(episodes))
    success = compare_success(results)
    assert [r.successes_a + r.successes_b for r in success] == [0, 0, 0] and math.isnan(success[-1].bf10)
    progress = compare_success(results, outcome="subtask>=1")
    assert [(r.outcome, r.successes_a, r.successes_b) for r in progress] == [("subtask>=1", 8, 2)] * 2 + [
        ("subtask>=1", 16, 4)
    ]
    assert progress[0].bf10 == pytest.approx(binomial_bf10(8, 10, 2, 10)) and progress[-1].bf10 > 3
    report = render_report(results, tmp_path).read_text()
    assert "| subtask>=1 | blendagger | hg_dagger | all | 16/20 | 4/20 |" in report
    with pytest.raises(AnalysisError, match="unknown outcome"):
        compare_success(results, outcome="subtask>=2")
