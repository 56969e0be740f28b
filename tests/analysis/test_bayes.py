"""JZS Bayes factors against BayesFactor's published values, and the BIC RM-ANOVA BF."""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest
from scipy import integrate

from server.analysis import AnalysisError
from server.analysis.bayes import (
    RSCALE_MEDIUM,
    bic_bf10,
    interpret,
    jzs_bf10,
    log_jzs_bf10,
    paired_bf10,
    rm_anova_bf10,
    two_sample_bf10,
)

# R's `sleep` data (extra hours of sleep, drug 1 and drug 2, same 10 patients).
SLEEP_1 = [0.7, -1.6, -0.2, -1.2, -0.1, 3.4, 3.7, 0.8, 0.0, 2.0]
SLEEP_2 = [1.9, 0.8, 1.1, 0.1, -0.1, 4.4, 5.5, 1.6, 4.6, 3.4]


def test_reproduces_bayesfactor_ttestbf_on_the_sleep_data() -> None:
    # BayesFactor manual: ttestBF(x = sleep$extra[1:10], y = sleep$extra[11:20], paired = TRUE)
    # -> "Alt., r=0.707 : 17.25888"; the classical t is -4.0621 with 9 df.
    result = paired_bf10(SLEEP_1, SLEEP_2)
    assert result.t == pytest.approx(-4.062128, abs=1e-6)
    assert result.bf10 == pytest.approx(17.25888, rel=1e-4)
    assert result.n == 10 and result.mean_difference == pytest.approx(-1.58)


@pytest.mark.parametrize(
    ("t", "n1", "n2", "expected"),
    [
        (3.5, 20, None, 17.185),  # one-sample / paired, n = 20 (pingouin's BayesFactor check)
        (3.5, 20, 20, 26.743),  # independent two-sample, 20 + 20
    ],
)
def test_reproduces_published_t_statistic_values(t: float, n1: int, n2: int | None, expected: float) -> None:
    assert jzs_bf10(t, n1, n2) == pytest.approx(expected, rel=1e-4)


def test_matches_the_integral_done_directly_in_g() -> None:
    t, n, r = 2.1, 15, RSCALE_MEDIUM
    df = n - 1

    def integrand(g: float) -> float:
        a = 1 + n * g * r**2
        return float(
            a**-0.5
            * (1 + t**2 / (a * df)) ** (-(df + 1) / 2)
            * (2 * math.pi) ** -0.5
            * g**-1.5
            * math.exp(-1 / (2 * g))
        )

    numerator, _ = integrate.quad(integrand, 0, np.inf)
    assert jzs_bf10(t, n) == pytest.approx(numerator / (1 + t**2 / df) ** (-(df + 1) / 2), rel=1e-7)


def test_symmetric_in_t_and_growing_with_t() -> None:
    ts = np.linspace(0.0, 8.0, 17)
    bfs = [jzs_bf10(t, 12) for t in ts]
    assert all(b2 > b1 for b1, b2 in itertools.pairwise(bfs))
    for t in (0.5, 2.0, 5.0):
        assert jzs_bf10(-t, 12) == pytest.approx(jzs_bf10(t, 12), rel=1e-12)


def test_null_evidence_grows_with_n_at_t_zero() -> None:
    bfs = [jzs_bf10(0.0, n) for n in (5, 20, 80, 320)]
    assert all(b2 < b1 < 1.0 for b1, b2 in itertools.pairwise(bfs))
    assert bfs[-1] < 1 / 3  # enough data is evidence *against* an effect


@pytest.mark.parametrize(("t", "n"), [(60.0, 200), (12.0, 30), (0.3, 8)])
def test_huge_evidence_stays_exact_in_log_space(t: float, n: int) -> None:
    mp = pytest.importorskip("mpmath")  # an independent 30-digit quadrature
    mp.mp.dps = 30
    r, df = mp.sqrt(2) / 2, n - 1

    def integrand(g: Any) -> Any:
        a = 1 + n * g * r**2
        return (
            a**-0.5
            * (1 + t**2 / (a * df)) ** (-(df + 1) / 2)
            * (2 * mp.pi) ** -0.5
            * g**-1.5
            * mp.e ** (-1 / (2 * g))
        )

    numerator = mp.quad(integrand, [0, 0.01, 0.1, 1, 10, 100, mp.inf])
    expected = float(mp.log(numerator / (1 + t**2 / df) ** (-(df + 1) / 2)))
    assert log_jzs_bf10(t, n) == pytest.approx(expected, rel=1e-9, abs=1e-9)


def test_overflowing_bayes_factors_are_inf() -> None:
    assert jzs_bf10(400.0, 2000) == math.inf  # exp overflow is reported as inf, not an error


def test_a_wider_prior_favours_the_null_more_at_small_t() -> None:
    assert jzs_bf10(1.0, 20, r=1.0) < jzs_bf10(1.0, 20, r=RSCALE_MEDIUM) < jzs_bf10(1.0, 20, r=0.3)


def test_two_sample_from_raw_data_equals_the_t_route() -> None:
    rng = np.random.default_rng(1)
    x, y = rng.normal(0.8, 1.0, 15), rng.normal(0.0, 1.0, 12)
    result = two_sample_bf10(x, y)
    assert result.bf10 == pytest.approx(jzs_bf10(result.t, 15, 12))


def test_rejects_degenerate_inputs() -> None:
    with pytest.raises(AnalysisError):
        paired_bf10([1.0, 2.0], [0.0, 1.0])  # zero-variance differences
    with pytest.raises(AnalysisError):
        paired_bf10([1.0], [0.0])
    with pytest.raises(AnalysisError):
        jzs_bf10(math.nan, 10)


def test_bic_bf_finds_a_real_method_effect_and_not_a_block_effect() -> None:
    rng = np.random.default_rng(4)
    tasks, rounds, methods, reps = ["a", "b", "c"], [1, 2, 3], ["blendagger", "hg_dagger"], 4
    rows = [(t, r, m) for t in tasks for r in rounds for m in methods for _ in range(reps)]
    block = np.array([{"a": 0.0, "b": 5.0, "c": -3.0}[t] for t, _, _ in rows])  # big task effect
    noise = rng.normal(0, 1, len(rows))
    method_effect = np.array([1.5 if m == "blendagger" else 0.0 for _, _, m in rows])
    labels = ([t for t, _, _ in rows], [r for _, r, _ in rows], [m for _, _, m in rows])
    with_effect = rm_anova_bf10(block + method_effect + noise, labels[2], labels[1], labels[0])
    without = rm_anova_bf10(block + noise, labels[2], labels[1], labels[0])
    assert with_effect > 100 and interpret(with_effect) == "evidence for an effect"
    assert without < 1.0


def test_bic_bf_by_hand() -> None:
    # y = 0, 0, 1, 1 with a two-level factor: the full model fits perfectly apart from noise.
    y = np.array([0.0, 0.2, 1.0, 1.2])
    ones = np.ones((4, 1))
    full = np.hstack([ones, np.array([[0.0], [0.0], [1.0], [1.0]])])
    rss0, rss1 = float(((y - y.mean()) ** 2).sum()), 0.04
    expected = math.exp((4 * math.log(rss0 / 4) + math.log(4) - 4 * math.log(rss1 / 4) - 2 * math.log(4)) / 2)
    assert bic_bf10(y, full, ones) == pytest.approx(expected)


@pytest.mark.parametrize(
    ("bf", "reading"),
    [
        (0.2, "evidence against an effect"),
        (1 / 3, "inconclusive"),
        (1.0, "inconclusive"),
        (3.0, "inconclusive"),
        (3.01, "evidence for an effect"),
        (math.nan, "not computed"),
    ],
)
def test_interpretation_uses_the_papers_thresholds(bf: float, reading: str) -> None:
    assert interpret(bf) == reading
