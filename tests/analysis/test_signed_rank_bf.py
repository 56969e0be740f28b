"""The signed-rank Bayes factor (van Doorn et al. 2020) against known cases: clearly shifted data
give BF10 >> 1, symmetric null data BF10 near or below 1, it agrees in direction with the JZS
t-test BF on normal data, depends on the data only through signs and ranks, and is seeded."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.analysis.bayes import paired_bf10
from server.analysis.exceptions import AnalysisError
from server.analysis.signed_rank_bf import SignedRankConfig, _truncated_normal, signed_rank_bf10

FAST = SignedRankConfig(n_samples=400, n_burnin=50, n_chains=2, seed=3)


def test_clearly_shifted_differences_give_strong_evidence() -> None:
    d = np.random.default_rng(0).normal(1.2, 1.0, 20)
    result = signed_rank_bf10(d, None, FAST)
    # The t test gives 517 here; the Savage-Dickey estimate far in the tail carries Monte Carlo
    # error (a few chains' draws dominate it), so only "strong evidence" is asserted.
    assert result.bf10 > 10 and result.delta_mean > 0.5 and result.n == 20


def test_symmetric_null_differences_give_no_evidence_for_an_effect() -> None:
    d = np.array([-3.0, -2.0, -1.5, -1.0, -0.5, 0.5, 1.0, 1.5, 2.0, 3.0, -0.2, 0.2])
    result = signed_rank_bf10(d, None, FAST)
    assert result.bf10 < 1.0 and abs(result.delta_mean) < 0.2
    assert result.w_plus == pytest.approx(sum(range(1, 13)) / 2)  # perfectly balanced signed ranks


@pytest.mark.parametrize("shift", [0.0, 0.3, 0.8])
def test_direction_agrees_with_the_t_test_on_normal_data(shift: float) -> None:
    rng = np.random.default_rng(11)
    x = rng.normal(shift, 1.0, 25)
    y = np.zeros(25)
    rank = signed_rank_bf10(x, y, FAST)
    t = paired_bf10(x, y)
    assert (rank.bf10 > 1) == (t.bf10 > 1)
    assert math.log(rank.bf10) == pytest.approx(t.log_bf10, abs=1.5)  # ranks lose a little information
    assert np.sign(rank.delta_mean) == np.sign(t.mean_difference)


def test_only_signs_and_ranks_matter_and_the_seed_fixes_the_result() -> None:
    d = np.array([0.3, -0.1, 0.8, 1.2, 0.05, 2.0, -0.4, 0.9])
    monotone = np.sign(d) * np.exp(3 * np.abs(d))  # same signs, same order of |d|
    assert signed_rank_bf10(d, None, FAST).bf10 == signed_rank_bf10(monotone, None, FAST).bf10
    assert signed_rank_bf10(d, None, FAST) == signed_rank_bf10(d, None, FAST)


def test_zero_differences_are_dropped_and_ties_are_allowed() -> None:
    d = np.array([0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 3.0, -1.0])
    result = signed_rank_bf10(d, None, FAST)
    assert (result.n, result.n_zero) == (6, 2) and math.isfinite(result.log_bf10)


def test_bad_input_is_refused() -> None:
    with pytest.raises(AnalysisError, match="non-zero"):
        signed_rank_bf10([0.0, 0.0, 1.0])
    with pytest.raises(AnalysisError, match="paired"):
        signed_rank_bf10([1.0, 2.0], [1.0])
    with pytest.raises(AnalysisError, match="finite"):
        signed_rank_bf10([1.0, math.nan, 2.0])
    with pytest.raises(AnalysisError):
        SignedRankConfig(rscale=0.0)


def test_truncated_normal_draws_match_the_truncated_moments() -> None:
    from scipy import stats

    rng = np.random.default_rng(0)
    n = 40000
    for mean, low, high in [(0.0, 1.0, 2.0), (0.0, -np.inf, -4.0), (3.0, 0.0, np.inf), (-1.0, 0.5, 0.7)]:
        draws = _truncated_normal(rng, np.full(n, mean), np.full(n, low), np.full(n, high))
        assert draws.min() >= low and draws.max() <= high
        expected = stats.truncnorm.mean(low - mean, high - mean) + mean
        assert draws.mean() == pytest.approx(expected, abs=0.02)
