"""The trial-set order is a balanced Latin square: positions and first-order carryover balanced."""

from __future__ import annotations

import itertools
from collections import Counter

import pytest

from server.lab.study.schedule import (
    PracticePlan,
    SetKind,
    TrialSetDesign,
    build_schedule,
    square_rows,
    trial_set_order,
    williams_square,
)

SETS4 = [TrialSetDesign(m, p) for m in ("blendagger", "hg_dagger") for p in ("base", "round1")]


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_each_set_in_each_position_equally_often(n: int) -> None:
    sets = [TrialSetDesign("blendagger", f"p{i}") for i in range(n)]
    orders = [trial_set_order(sets, seed=7, row=r) for r in range(square_rows(n))]
    for position in range(n):
        counts = Counter(order[position].key for order in orders)
        assert len(counts) == n and len(set(counts.values())) == 1


@pytest.mark.parametrize("n", [2, 3, 4, 6])
def test_first_order_carryover_is_balanced(n: int) -> None:
    sets = [TrialSetDesign("blendagger", f"p{i}") for i in range(n)]
    orders = [trial_set_order(sets, seed=3, row=r) for r in range(square_rows(n))]
    pairs = Counter((a.key, b.key) for order in orders for a, b in itertools.pairwise(order))
    assert len(pairs) == n * (n - 1)  # every ordered pair occurs ...
    assert len(set(pairs.values())) == 1  # ... equally often


def test_rows_are_permutations_and_reproducible() -> None:
    assert all(sorted(row) == list(range(4)) for row in williams_square(4))
    assert trial_set_order(SETS4, 11, 2) == trial_set_order(SETS4, 11, 2)
    seeds = {tuple(s.key for s in trial_set_order(SETS4, seed, 0)) for seed in range(20)}
    assert len(seeds) > 1  # the seed changes the counterbalancing


def test_schedule_practice_then_trial_sets() -> None:
    order = trial_set_order(SETS4, 0, 1)
    sets = build_schedule(order, PracticePlan(True, 2, 2), trials_per_set=5)
    kinds = [s.kind for s in sets]
    assert kinds[:4] == [
        SetKind.PRACTICE_DEVICE,
        SetKind.PRACTICE_TELEOP,
        SetKind.PRACTICE_METHOD,
        SetKind.PRACTICE_METHOD,
    ]
    assert [s.method for s in sets[2:4]] == list(dict.fromkeys(o.method for o in order))
    assert [s.key for s in sets[4:]] == [o.key for o in order]
    assert all(s.questionnaire and s.n_trials == 5 for s in sets[4:])
    assert [s.position for s in sets] == list(range(len(sets)))
