"""kNN state distance, the leave-one-out OOD threshold and the OOD share on a known neighbour set."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from server.analysis import AnalysisError
from server.analysis.state_distance import StateDistanceConfig, StateIndex

Array = npt.NDArray[Any]


def _line(n: int) -> Array:
    """Training states 0, 1, ..., n-1 on the x axis of a 2-D joint space."""
    return np.stack([np.arange(n, dtype=float), np.zeros(n)], axis=1)


def test_mean_distance_to_the_k_nearest_training_states() -> None:
    index = StateIndex(_line(21), StateDistanceConfig(neighbours=2))
    # 0.5 -> neighbours 0 and 1 at 0.5 each; (3, 4) -> neighbours 3 and 2 (or 4) at 4 and sqrt(17).
    got = index.distances([[0.5, 0.0], [3.0, 4.0], [10.0, 0.0]])
    np.testing.assert_allclose(got, [0.5, (4.0 + math.sqrt(17.0)) / 2, 0.5])


def test_the_default_uses_ten_neighbours() -> None:
    index = StateIndex(_line(30))
    # x = 0: neighbours 0..9 at distances 0..9, mean 4.5.
    assert index.distances([[0.0, 0.0]])[0] == pytest.approx(4.5)


def test_leave_one_out_excludes_only_the_point_itself() -> None:
    index = StateIndex(_line(5), StateDistanceConfig(neighbours=2))
    # 0 -> {1, 2}: 1.5; 1 -> {0, 2}: 1; 2 -> {1, 3}: 1; 3: 1; 4 -> {3, 2}: 1.5.
    np.testing.assert_allclose(index.leave_one_out_distances(), [1.5, 1.0, 1.0, 1.0, 1.5])
    duplicated = StateIndex(np.array([[0.0], [0.0], [1.0], [5.0]]), StateDistanceConfig(neighbours=1))
    # A duplicate stays the other copy's neighbour at distance 0.
    np.testing.assert_allclose(duplicated.leave_one_out_distances(), [0.0, 0.0, 1.0, 4.0])


def test_threshold_is_the_percentile_of_training_distances() -> None:
    index = StateIndex(_line(5), StateDistanceConfig(neighbours=2, ood_percentile=99.0))
    assert index.threshold == pytest.approx(np.percentile([1.5, 1.0, 1.0, 1.0, 1.5], 99.0))
    # Inside the line: 0.5 (< 1.5); far off it: about 10 (> 1.5).
    assert index.ood_share([[2.0, 0.5], [2.0, 10.0], [1.5, 0.0], [100.0, 0.0]]) == pytest.approx(0.5)
    assert math.isnan(index.ood_share(np.zeros((0, 2))))


def test_rejects_too_little_training_data_and_bad_queries() -> None:
    with pytest.raises(AnalysisError):
        StateIndex(_line(10))  # 10 states cannot give 10 leave-one-out neighbours
    with pytest.raises(AnalysisError):
        StateDistanceConfig(neighbours=0)
    with pytest.raises(AnalysisError):
        StateDistanceConfig(ood_percentile=101.0)
    with pytest.raises(AnalysisError):
        StateIndex(_line(20)).distances(np.zeros((3, 3)))
