"""Intervention segmentation, action discontinuity, timing, alpha and duration: hand-computed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.analysis import AnalysisError
from server.analysis.interventions import (
    Intervention,
    MeanSd,
    action_discontinuities,
    alpha_during_interventions,
    collection_time_s,
    intervention_timing,
    mean_sd,
    pool_mean_sd,
    segment_interventions,
    step_norms,
)


@pytest.mark.parametrize(
    ("mask", "expected"),
    [
        ([], []),
        ([0, 0, 0], []),
        ([1, 1, 1], [(0, 3)]),  # the whole episode
        ([1, 1, 0, 0], [(0, 2)]),  # at the start
        ([0, 0, 1, 1], [(2, 4)]),  # at the end
        ([0, 1, 0], [(1, 2)]),  # single step
        ([1, 0, 1, 0, 1], [(0, 1), (2, 3), (4, 5)]),  # single steps at both ends
        ([0, 1, 1, 0, 0, 1, 1, 1, 0], [(1, 3), (5, 8)]),
    ],
)
def test_segmentation_edge_cases(mask: list[int], expected: list[tuple[int, int]]) -> None:
    assert segment_interventions(np.array(mask, dtype=bool)) == [Intervention(a, b) for a, b in expected]


def test_any_group_makes_an_intervention_step() -> None:
    per_group = np.array([[0, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0], [1, 1, 1]], dtype=bool)  # (T, G)
    assert segment_interventions(per_group) == [Intervention(1, 3), Intervention(4, 5)]
    assert Intervention(1, 3).length == 2
    with pytest.raises(AnalysisError):
        segment_interventions(np.zeros((2, 2, 2), dtype=bool))


def test_step_norms_use_arm_dims_only_by_default() -> None:
    actions = np.zeros((3, 7))
    actions[1, :2] = [3.0, 4.0]  # |(3, 4)| = 5
    actions[2, 6] = 1.0  # gripper only
    norms = step_norms(actions)
    assert math.isnan(norms[0])
    np.testing.assert_allclose(norms[1:], [5.0, 5.0])  # tick 2 returns (3, 4) -> 0
    np.testing.assert_allclose(step_norms(actions, dims=range(7))[2], math.sqrt(25 + 1))


def test_discontinuity_pairs_each_transition_across_the_boundary() -> None:
    # executed x: autonomous 0.0, intervention at ticks 2..3 (0.4 then 0.6), back to 0.1.
    executed = np.zeros((6, 7))
    executed[:, 0] = [0.0, 0.0, 0.4, 0.6, 0.1, 0.1]
    ivs = [Intervention(2, 4)]
    jumps = action_discontinuities(executed, ivs)
    np.testing.assert_allclose(jumps.start, [0.4])  # a_2 - a_1: first intervention step vs before
    np.testing.assert_allclose(jumps.end, [0.5])  # a_4 - a_3: first step after vs last step


def test_discontinuity_is_undefined_at_the_episode_edges() -> None:
    executed = np.arange(5 * 7, dtype=float).reshape(5, 7)
    jumps = action_discontinuities(executed, [Intervention(0, 2), Intervention(3, 5)])
    assert math.isnan(jumps.start[0]) and math.isnan(jumps.end[1])  # starts at 0 / ends at T
    np.testing.assert_allclose([jumps.end[0], jumps.start[1]], [7 * math.sqrt(6)] * 2)


def test_single_step_intervention_has_both_transitions() -> None:
    executed = np.zeros((3, 7))
    executed[1, 2] = 0.3
    jumps = action_discontinuities(executed, [Intervention(1, 2)])
    np.testing.assert_allclose([jumps.start[0], jumps.end[0]], [0.3, 0.3])


def test_timing_reports_onset_and_release_ticks() -> None:
    ivs = segment_interventions(np.array([1, 0, 0, 1, 1, 0, 1], dtype=bool))
    timing = intervention_timing(ivs, 7)
    assert timing.onset == (0, 3, 6)
    assert timing.release == (1, 5)  # the last intervention runs to the end: no release


def test_alpha_uses_controlled_groups_at_intervention_steps() -> None:
    alpha = np.array([[1.0, 1.0, 1.0], [0.5, 1.0, 1.0], [0.25, 0.2, 1.0], [1.0, 1.0, 1.0]])
    flags = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 0, 0]], dtype=bool)
    summary = alpha_during_interventions(alpha, flags)
    values = [0.5, 0.25, 0.2]
    assert summary.n == 3
    assert summary.mean == pytest.approx(np.mean(values))
    assert summary.sd == pytest.approx(np.std(values, ddof=1))
    empty = alpha_during_interventions(alpha, np.zeros_like(flags))
    assert empty.n == 0 and math.isnan(empty.mean)
    with pytest.raises(AnalysisError):
        alpha_during_interventions(alpha, flags[:, :2])


def test_pooling_equals_the_summary_of_the_union() -> None:
    rng = np.random.default_rng(3)
    parts = [rng.normal(size=n) for n in (1, 4, 9)]
    pooled = pool_mean_sd([mean_sd(p) for p in parts] + [MeanSd(0, math.nan, math.nan)])
    union = mean_sd(np.concatenate(parts))
    assert pooled.n == union.n
    assert pooled.mean == pytest.approx(union.mean)
    assert pooled.sd == pytest.approx(union.sd)


def test_collection_time_counts_every_tick_period() -> None:
    assert collection_time_s(np.arange(90) / 30.0, 30.0) == pytest.approx(3.0)
    assert collection_time_s(np.array([]), 30.0) == 0.0
    with pytest.raises(AnalysisError):
        collection_time_s(np.zeros(3), 0.0)
