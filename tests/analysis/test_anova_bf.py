"""The JZS ANOVA Bayes factor (anovaBF's model) against BayesFactor's documented values."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from server.analysis import AnalysisError
from server.analysis.anova_bf import (
    Factor,
    _columns,
    _log_bf_g,
    _log_prior,
    effect_bf10,
    log_bf_against_intercept,
    rm_anova_jzs_bf10,
)
from server.analysis.bayes import jzs_bf10, two_sample_bf10
from tests.analysis.test_bayes import SLEEP_1, SLEEP_2

Array = npt.NDArray[Any]

SLEEP = np.array(SLEEP_1 + SLEEP_2)
GROUP = [1] * 10 + [2] * 10
PATIENT = list(range(10)) * 2


def _grid_log_bf(y: Array, factors: list[Factor], points: int = 241) -> float:
    """ln BF by brute-force trapezoid integration over (ln g1, ln g2) on a wide grid."""
    blocks = [_columns(f) for f in factors]
    x = np.hstack(blocks)
    x = x - x.mean(axis=0)
    yc = y - y.mean()
    g_map = np.concatenate([np.full(b.shape[1], i) for i, b in enumerate(blocks)]).astype(np.int64)
    rscales = np.array([1.0 if f.random else 0.5 for f in factors])
    axis = np.linspace(-15.0, 35.0, points)
    q1, q2 = np.meshgrid(axis, axis, indexing="ij")
    q = np.stack([q1.ravel(), q2.ravel()], axis=1)
    log_f = _log_bf_g(q, x.T @ x, x.T @ yc, float(yc @ yc), g_map, y.shape[0]) + _log_prior(q, rscales)
    top = log_f.max()
    inner = np.trapz(np.exp(log_f - top).reshape(q1.shape), axis, axis=1)
    return float(top + math.log(np.trapz(inner, axis)))


def test_sleep_data_as_in_the_bayesfactor_manual() -> None:
    # anovaBF's manual: anovaBF(extra ~ group + ID, data = sleep, whichRandom = "ID") "gives a
    # Bayes factor of about 11.6" (BayesFactor's own Monte Carlo estimate, ~1% error).
    bf = effect_bf10(SLEEP, Factor(GROUP), [Factor(PATIENT, random=True)])
    assert bf == pytest.approx(11.6, rel=0.02)
    # The same integral by brute force (2 g's): the sampler is accurate to well under 0.1%.
    full = _grid_log_bf(SLEEP, [Factor(GROUP), Factor(PATIENT, random=True)])
    null = log_bf_against_intercept(SLEEP, [Factor(PATIENT, random=True)]).log_bf
    assert bf == pytest.approx(math.exp(full - null), rel=1e-3)


def test_one_two_level_fixed_factor_is_the_two_sample_t_test() -> None:
    # BayesFactor's identity (singleGBayesFactor): a two-level fixed factor with scale r is the
    # JZS two-sample t test with scale r * sqrt(2); 1/2 "medium" <-> sqrt(2)/2 "medium".
    log_bf = log_bf_against_intercept(SLEEP, [Factor(GROUP)]).log_bf
    assert math.exp(log_bf) == pytest.approx(two_sample_bf10(SLEEP_1, SLEEP_2).bf10, rel=1e-6)
    wide = log_bf_against_intercept(SLEEP, [Factor(GROUP, rscale=1.0)]).log_bf
    t = two_sample_bf10(SLEEP_1, SLEEP_2).t
    assert math.exp(wide) == pytest.approx(jzs_bf10(t, 10, 10, r=math.sqrt(2.0)), rel=1e-6)


def test_sampler_matches_brute_force_on_a_three_level_design() -> None:
    rng = np.random.default_rng(5)
    method = np.repeat([0, 1, 2], 8)
    task = np.tile([0, 1, 2, 3], 6)
    y = rng.normal(size=24) + 0.6 * method + 0.8 * task
    factors = [Factor(list(method)), Factor(list(task), random=True)]
    sampled = log_bf_against_intercept(y, factors)
    assert sampled.log_bf == pytest.approx(_grid_log_bf(y, factors), abs=2e-3)
    assert sampled.rel_error < 0.01


def test_invariant_to_the_units_of_y() -> None:
    rng = np.random.default_rng(2)
    method, rounds, task = rng.integers(0, 2, 40), rng.integers(1, 4, 40), rng.integers(0, 2, 40)
    y = rng.normal(size=40) + 0.5 * method
    bf = rm_anova_jzs_bf10(y, list(method), list(rounds), list(task))
    assert rm_anova_jzs_bf10(30.0 * y - 7.0, list(method), list(rounds), list(task)) == pytest.approx(
        bf, rel=1e-6
    )


def test_evidence_for_against_and_not_fooled_by_task_effects() -> None:
    rng = np.random.default_rng(8)
    method = np.repeat([0, 1], 36)
    rounds = np.tile(np.repeat([1, 2, 3], 12), 2)
    task = np.tile([0, 1, 2], 24)
    task_effect = np.array([0.0, 4.0, -3.0])[task]
    noise = rng.normal(size=72)
    labels = (list(method), list(rounds), list(task))
    assert rm_anova_jzs_bf10(task_effect + noise + 1.2 * method, *labels) > 100
    assert rm_anova_jzs_bf10(task_effect + noise, *labels) < 1 / 3


def test_refuses_what_it_cannot_estimate() -> None:
    with pytest.raises(AnalysisError):
        effect_bf10([1.0, 2.0, 3.0], Factor([0, 0, 0]), [])  # one method only
    with pytest.raises(AnalysisError):
        log_bf_against_intercept([1.0, 1.0, 1.0, 1.0], [Factor([0, 0, 1, 1])])  # no variance
    with pytest.raises(AnalysisError):
        log_bf_against_intercept([1.0, 2.0, 3.0], [Factor([0, 1, 2])])  # as many effects as data
