"""The 20% responsiveness rule, latencies and the median with never-reached interventions."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from server.analysis import AnalysisError
from server.analysis.episode_metrics import controlled_dims
from server.analysis.interventions import Intervention, segment_interventions
from server.analysis.responsiveness import (
    NeverReached,
    matching_ticks,
    median_responsiveness,
    response_latencies,
)
from tests.analysis.synthetic import GROUPS, RATE_HZ, arbitrated_columns

Array = npt.NDArray[Any]

XY = np.array([True, True, False, False, False, False, False])


def _one(human: list[float], executed: list[float], controlled: Array = XY) -> bool:
    h = np.zeros((1, 7))
    e = np.zeros((1, 7))
    h[0, : len(human)], e[0, : len(executed)] = human, executed
    return bool(matching_ticks(h, e, controlled[None])[0])


@pytest.mark.parametrize(
    ("human", "executed", "expected"),
    [
        ([0.0, 1.0], [0.0, 1.19], True),  # speed ratio 1.19
        ([0.0, 1.0], [0.0, 1.21], False),  # speed ratio 1.21
        ([0.0, 1.0], [0.0, 0.81], True),
        ([0.0, 1.0], [0.0, 0.79], False),
        ([0.0, 0.5], [0.5 * math.sqrt(1 - 0.81**2), 0.5 * 0.81], True),  # |e| = |h|, cos = 0.81
        ([0.0, 0.5], [0.5 * math.sqrt(1 - 0.79**2), 0.5 * 0.79], False),  # cos = 0.79
        ([0.0, 0.5], [0.0, -0.5], False),  # right speed, opposite direction
        ([0.0, 0.5], [0.0, 0.0], False),  # the robot does not move
        ([0.0, 0.0], [0.0, 0.0], False),  # no command: nothing to reach
    ],
)
def test_the_twenty_percent_rule_at_its_boundaries(
    human: list[float], executed: list[float], expected: bool
) -> None:
    assert _one(human, executed) is expected


def test_dims_the_operator_does_not_control_are_ignored() -> None:
    # The operator commands xy only; the policy's z and the gripper pass through untouched.
    assert _one([0.0, 0.5], [0.0, 0.5, 0.9, 0.0, 0.0, 0.0, 1.0])
    everything = np.ones(7, dtype=bool)
    assert not _one([0.0, 0.5], [0.0, 0.5, 0.9, 0.0, 0.0, 0.0, 0.0], everything)


def test_rotation_is_part_of_the_command_when_controlled() -> None:
    rot = np.array([False, False, False, True, True, True, False])
    assert _one([0, 0, 0, 0.3, 0.0, 0.4], [0, 0, 0, 0.3, 0.0, 0.4], rot)
    assert not _one([0, 0, 0, 0.3, 0.0, 0.4], [0, 0, 0, -0.3, 0.0, 0.4], rot)  # cos = 0.28


@pytest.mark.parametrize("k", [0, 1, 3, 5])
def test_latency_is_the_tick_the_command_is_reached(k: int) -> None:
    n, onset = 20, 4
    human = np.zeros((n, 7))
    human[onset:15, 1] = 0.6
    executed = human * 0.5  # half the commanded speed: not within 20%
    executed[onset + k : 15] = human[onset + k : 15]
    controlled = np.zeros((n, 7), dtype=bool)
    controlled[onset:15, :2] = True
    times = np.arange(n) / RATE_HZ
    matches = matching_ticks(human, executed, controlled)
    [latency] = response_latencies(matches, [Intervention(onset, 15)], times)
    assert latency.ticks == k
    assert latency.seconds == pytest.approx(k / RATE_HZ)


def test_an_intervention_that_never_gets_there() -> None:
    matches = np.array([0, 0, 0, 0, 1], dtype=bool)  # matching only after the intervention
    [latency] = response_latencies(matches, [Intervention(1, 4)], np.arange(5) / RATE_HZ)
    assert latency == (None, None)


def test_hg_dagger_onset_through_the_real_arbitration() -> None:
    # alpha halves from 1 at each tick (EMA 0.5, target 0): 0.5, 0.25, 0.125. With the policy
    # at (0.6, 0) and the operator at (0, 0.8): |e| / |h| = 0.625, 0.773, 0.880 -> tick 2.
    cols = arbitrated_columns(30, [(10, 20)], "hg_dagger")
    ivs = segment_interventions(cols["intervening"])
    assert ivs == [Intervention(10, 20)]
    matches = matching_ticks(cols["human"], cols["executed"], controlled_dims(cols["intervening"], GROUPS, 7))
    [latency] = response_latencies(matches, ivs, np.arange(30) / RATE_HZ)
    assert latency.ticks == 2


def test_median_handles_never_reached_explicitly() -> None:
    slowest = median_responsiveness([0.1, None, 0.3])
    assert slowest == (0.3, 3, 1)  # None ranks above every value
    excluded = median_responsiveness([0.1, None, 0.3], NeverReached.EXCLUDE)
    assert excluded.median_s == pytest.approx(0.2) and excluded.n_never_reached == 1
    assert math.isinf(median_responsiveness([0.1, None]).median_s)  # half never get there
    assert math.isnan(median_responsiveness([]).median_s)
    assert median_responsiveness([0.4, 0.1, 0.2, 0.3]).median_s == pytest.approx(0.25)


def test_rejects_mismatched_shapes_and_tolerances() -> None:
    with pytest.raises(AnalysisError):
        matching_ticks(np.zeros((2, 7)), np.zeros((3, 7)), np.zeros((2, 7), dtype=bool))
    with pytest.raises(AnalysisError):
        matching_ticks(np.zeros((2, 7)), np.zeros((2, 7)), np.zeros((2, 7), dtype=bool), tolerance=1.5)
