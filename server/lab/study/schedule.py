"""A participant's schedule: practice, then the trial sets in a counterbalanced order. Pure.

The trial sets are the study's methods x policies. Their order follows a balanced Latin square
(Williams 1949, "Experimental designs balanced for the estimation of residual effects of
treatments"): for n sets the first row is 0, 1, n-1, 2, n-2, ...; row r adds r modulo n. With an
even n its n rows put each set in each position once and let each set follow each other set
exactly once (first-order carryover balanced); with an odd n the square and its mirror image
(2n rows) do. The seed permutes which set plays which symbol of the square, so two studies with
different seeds counterbalance differently but each is reproducible. Participant k (0-based, in
the order they were added) takes row ``k mod rows``.

Practice comes first (docs/user-study.md): device practice, ``teleop_trials`` with full
teleoperation, then ``trials_per_method`` with each method, in the order in which the methods
first appear in the participant's trial-set order (so practice is counterbalanced as well).
"""

from __future__ import annotations

import enum
import random
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

TELEOP_MODE: Final = "teleop"


class SetKind(enum.StrEnum):
    PRACTICE_DEVICE = "practice_device"
    PRACTICE_TELEOP = "practice_teleop"
    PRACTICE_METHOD = "practice_method"
    TRIAL = "trial"


@dataclass(frozen=True)
class TrialSetDesign:
    """One condition: a method (an arbitration mode) applied to a policy (by its label)."""

    method: str
    policy: str

    @property
    def key(self) -> str:
        return f"{self.method}|{self.policy}"


@dataclass(frozen=True)
class PracticePlan:
    device_practice: bool = True
    teleop_trials: int = 2
    trials_per_method: int = 2

    def __post_init__(self) -> None:
        for name in ("teleop_trials", "trials_per_method"):
            if not 0 <= getattr(self, name) <= 10:
                raise ValueError(f"practice.{name} must be in 0..10")


@dataclass(frozen=True)
class ScheduledSet:
    """One set of a participant's schedule; ``n_trials`` 0 means untimed (device practice)."""

    position: int
    kind: SetKind
    method: str
    policy: str
    n_trials: int
    questionnaire: bool

    @property
    def key(self) -> str:
        return f"{self.method}|{self.policy}"


def williams_square(n: int) -> list[list[int]]:
    """The rows of a balanced Latin square over ``0..n-1`` (2n rows for odd n)."""
    if n < 1:
        raise ValueError("a Latin square needs at least one condition")
    first = [0]
    low, high = 1, n - 1
    while len(first) < n:
        first.append(low)
        low += 1
        if len(first) < n:
            first.append(high)
            high -= 1
    rows = [[(value + r) % n for value in first] for r in range(n)]
    if n % 2 == 1 and n > 1:
        rows += [list(reversed(row)) for row in rows]
    return rows


def trial_set_order(sets: Sequence[TrialSetDesign], seed: int, row: int) -> list[TrialSetDesign]:
    """The trial sets in the order of row ``row`` (taken modulo the number of rows)."""
    if len({s.key for s in sets}) != len(sets):
        raise ValueError("trial sets must be distinct")
    square = williams_square(len(sets))
    symbols = list(range(len(sets)))
    random.Random(seed).shuffle(symbols)  # symbol -> set index, fixed by the seed
    return [sets[symbols[value]] for value in square[row % len(square)]]


def square_rows(n_sets: int) -> int:
    return len(williams_square(n_sets))


def build_schedule(
    order: Sequence[TrialSetDesign], practice: PracticePlan, trials_per_set: int
) -> list[ScheduledSet]:
    """Practice then the trial sets in ``order`` (an order from :func:`trial_set_order`, or staff's)."""
    if not 1 <= trials_per_set <= 50:
        raise ValueError("trials_per_set must be in 1..50")
    sets: list[ScheduledSet] = []

    def add(kind: SetKind, method: str, policy: str, n_trials: int, questionnaire: bool) -> None:
        sets.append(ScheduledSet(len(sets), kind, method, policy, n_trials, questionnaire))

    first_policy = order[0].policy if order else ""
    if practice.device_practice:
        add(SetKind.PRACTICE_DEVICE, TELEOP_MODE, first_policy, 0, False)
    if practice.teleop_trials:
        add(SetKind.PRACTICE_TELEOP, TELEOP_MODE, first_policy, practice.teleop_trials, False)
    if practice.trials_per_method:
        methods = list(dict.fromkeys(s.method for s in order))
        for method in methods:
            add(SetKind.PRACTICE_METHOD, method, first_policy, practice.trials_per_method, False)
    for design in order:
        add(SetKind.TRIAL, design.method, design.policy, trials_per_set, True)
    return sets
