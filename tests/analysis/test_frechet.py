"""Discrete Fréchet distance on small known curves, and the closest-segment search."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from server.analysis import AnalysisError
from server.analysis.frechet import closest_segment, discrete_frechet

Array = npt.NDArray[Any]


def naive_frechet(p: Array, q: Array) -> float:
    """Eiter & Mannila's recursion, cell by cell."""
    n, m = len(p), len(q)
    ca = np.full((n, m), np.inf)
    for i in range(n):
        for j in range(m):
            c = float(np.linalg.norm(p[i] - q[j]))
            if i == 0 and j == 0:
                ca[i, j] = c
            elif i == 0:
                ca[i, j] = max(c, ca[0, j - 1])
            elif j == 0:
                ca[i, j] = max(c, ca[i - 1, 0])
            else:
                ca[i, j] = max(c, min(ca[i - 1, j], ca[i - 1, j - 1], ca[i, j - 1]))
    return float(ca[-1, -1])


def test_parallel_segments_are_their_separation_apart() -> None:
    p = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]
    q = [[0.0, 1.0], [1.0, 1.0], [2.0, 1.0]]
    assert discrete_frechet(p, q) == pytest.approx(1.0)


def test_identical_and_resampled_curves() -> None:
    p = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert discrete_frechet(p, p) == 0.0
    # The same line sampled at its ends only: the middle vertex is 1 away from both.
    assert discrete_frechet(p, [[0.0, 0.0], [2.0, 0.0]]) == pytest.approx(1.0)
    # Repeating vertices does not change the discrete Fréchet distance.
    assert discrete_frechet(p, [[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 0.0]]) == 0.0


def test_reversed_curve_must_match_ends_to_ends() -> None:
    p = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]
    assert discrete_frechet(p, p[::-1]) == pytest.approx(2.0)


def test_classic_dog_walk_example() -> None:
    # Alt & Godau style zigzag: the man walks a straight line, the dog zigzags 1 above/below.
    man = [[x, 0.0] for x in range(5)]
    dog = [[x, 1.0 if x % 2 else -1.0] for x in range(5)]
    assert discrete_frechet(man, dog) == pytest.approx(1.0)
    # A single point against a curve: the farthest vertex.
    assert discrete_frechet([[0.0, 0.0]], [[3.0, 4.0], [0.0, 1.0]]) == pytest.approx(5.0)


def test_one_dimensional_curves_accept_flat_arrays() -> None:
    assert discrete_frechet([0.0, 1.0, 2.0], [0.5, 1.5, 2.5]) == pytest.approx(0.5)


curves = st.integers(1, 7).flatmap(
    lambda n: arrays(np.float64, (n, 2), elements=st.floats(-5, 5, allow_nan=False, width=32))
)


@settings(max_examples=60, deadline=None)
@given(curves, curves, curves)
def test_matches_the_recursion_and_is_a_pseudometric(p: Array, q: Array, r: Array) -> None:
    d_pq = discrete_frechet(p, q)
    assert d_pq == pytest.approx(naive_frechet(p, q), abs=1e-9)
    assert d_pq == pytest.approx(discrete_frechet(q, p), abs=1e-9)
    assert d_pq <= discrete_frechet(p, r) + discrete_frechet(r, q) + 1e-9


def test_rejects_bad_curves() -> None:
    with pytest.raises(AnalysisError):
        discrete_frechet(np.zeros((0, 2)), np.zeros((3, 2)))
    with pytest.raises(AnalysisError):
        discrete_frechet(np.zeros((2, 2)), np.zeros((3, 3)))
    with pytest.raises(AnalysisError):
        discrete_frechet([[np.nan, 0.0]], [[0.0, 0.0]])


def test_closest_segment_finds_an_embedded_copy() -> None:
    rng = np.random.default_rng(0)
    training = [rng.normal(size=(30, 3)), rng.normal(size=(40, 3))]
    query = training[1][12:20] + 0.01
    match = closest_segment(query, training)
    assert (match.trajectory, match.start) == (1, 12)
    assert match.distance == pytest.approx(0.01 * math.sqrt(3))


def test_windows_never_span_two_trajectories() -> None:
    a = np.array([[0.0], [1.0], [2.0]])
    b = np.array([[3.0], [4.0], [5.0]])
    query = np.array([[2.0], [3.0]])  # exact only across the boundary of a and b
    match = closest_segment(query, [a, b])
    assert match.distance == pytest.approx(1.0)  # best within one: [1, 2] or [3, 4]


def test_no_trajectory_as_long_as_the_query() -> None:
    match = closest_segment(np.zeros((5, 2)), [np.zeros((4, 2))])
    assert math.isnan(match.distance) and match.trajectory == -1


@pytest.mark.parametrize("batch", [1, 3, 2048])
def test_pruned_search_equals_brute_force(batch: int) -> None:
    rng = np.random.default_rng(batch)
    for _ in range(10):
        n = int(rng.integers(1, 6))
        training = [np.cumsum(rng.normal(size=(int(rng.integers(5, 15)), 2)), axis=0) for _ in range(3)]
        query = np.cumsum(rng.normal(size=(n, 2)), axis=0)
        brute = min(naive_frechet(query, t[w : w + n]) for t in training for w in range(len(t) - n + 1))
        assert closest_segment(query, training, batch=batch).distance == pytest.approx(brute, abs=1e-9)


@pytest.mark.parametrize("width", [1, 2, 3, 4, 7, 16, 40])
def test_window_bounds_helpers(width: int) -> None:
    from server.analysis.frechet import _lock_step, _sliding_max, _sliding_min

    values = np.random.default_rng(width).normal(size=(3, 40))
    windows = np.lib.stride_tricks.sliding_window_view(values, width, axis=-1)
    np.testing.assert_array_equal(_sliding_min(values, width), windows.min(axis=-1))
    np.testing.assert_array_equal(_sliding_max(values, width), windows.max(axis=-1))
    cost = np.random.default_rng(0).random((width, 40))
    expected = [max(cost[i, w + i] for i in range(width)) for w in range(40 - width + 1)]
    np.testing.assert_array_equal(_lock_step(cost, width), expected)


def test_early_abandoning_only_drops_windows_that_cannot_win() -> None:
    from scipy.spatial.distance import cdist

    from server.analysis.frechet import _frechet_windows

    rng = np.random.default_rng(11)
    query, training = rng.normal(size=(12, 2)), rng.normal(size=(80, 2))
    cost = cdist(query, training)
    offsets = np.arange(80 - 12 + 1)
    exact = _frechet_windows(cost, offsets, 12)
    bound = float(np.quantile(exact, 0.3))
    pruned = _frechet_windows(cost, offsets, 12, bound=bound)
    kept = np.isfinite(pruned)
    np.testing.assert_allclose(pruned[kept], exact[kept])
    assert (exact[~kept] >= bound).all() and (~kept).any()
    assert kept[exact < bound].all()
