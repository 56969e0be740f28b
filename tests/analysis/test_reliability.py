"""Cronbach's alpha against hand computation and its limiting cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.analysis.exceptions import AnalysisError
from server.analysis.reliability import cronbach_alpha, reverse_items


def test_hand_computed_alpha() -> None:
    answers = np.array([[1, 2, 2], [2, 2, 3], [3, 4, 3], [4, 4, 5], [5, 5, 4]], dtype=float)
    k = 3
    item_var = answers.var(axis=0, ddof=1).sum()  # 2.5 + 1.8 + 1.3 = 5.6
    total_var = answers.sum(axis=1).var(ddof=1)  # totals 5, 7, 10, 13, 14: 14.7
    expected = k / (k - 1) * (1 - item_var / total_var)
    result = cronbach_alpha(answers)
    assert result.alpha == pytest.approx(expected) and (result.n, result.k) == (5, 3)
    assert result.alpha == pytest.approx(1.5 * (1 - 5.6 / 14.7))


def test_identical_items_give_one_and_reverse_coding_restores_it() -> None:
    base = np.array([1.0, 3.0, 4.0, 6.0, 7.0])
    same = np.column_stack([base, base, base])
    assert cronbach_alpha(same).alpha == pytest.approx(1.0)
    worded_against = np.column_stack([base, base, 8.0 - base])  # the third item is reverse-coded
    assert cronbach_alpha(worded_against).alpha < 0.5  # read as is, it cancels the others
    assert cronbach_alpha(worded_against, [False, False, True], 1, 7).alpha == pytest.approx(1.0)


def test_independent_items_give_alpha_near_zero() -> None:
    rng = np.random.default_rng(0)
    assert abs(cronbach_alpha(rng.integers(1, 8, size=(400, 3))).alpha) < 0.15


def test_incomplete_rows_are_left_out_and_bad_input_refused() -> None:
    answers = np.array([[1, 2], [2, 3], [math.nan, 1], [4, 4]])
    assert cronbach_alpha(answers).n == 3
    assert math.isnan(cronbach_alpha([[2, 2], [2, 2]]).alpha)  # no variance
    with pytest.raises(AnalysisError, match="2 items"):
        cronbach_alpha([[1], [2]])
    with pytest.raises(AnalysisError, match="complete rows"):
        cronbach_alpha([[1, 2]])
    with pytest.raises(AnalysisError):
        reverse_items([[1, 2]], [True], 1, 7)
