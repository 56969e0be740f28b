"""The schedule a real simulated run used is counterbalanced, read back from its export."""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path

import pytest

from server.lab.study.design import StudyDesign
from server.lab.study.schedule import SetKind, trial_set_order

pytest.importorskip("mujoco")


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8") as file:
        return list(csv.DictReader(file))


def test_trial_sets_ran_in_latin_square_order(sim_export: Path) -> None:
    design = StudyDesign.from_json(json.loads((sim_export / "study.json").read_text())["design"])
    keys = sorted(s.key for s in design.trial_sets)
    assert len(keys) == 4  # 2 methods x 2 policies
    ran: dict[str, list[tuple[int, str]]] = defaultdict(list)
    for trial in _rows(sim_export / "trials.csv"):
        if trial["kind"] == SetKind.TRIAL.value:
            ran[trial["pseudonym"]].append((int(trial["study_set"]), f"{trial['method']}|{trial['policy']}"))
    orders = {who: [key for _, key in sorted(sets)] for who, sets in ran.items()}
    rows = {p["pseudonym"]: int(p["latin_square_row"]) for p in _rows(sim_export / "participants.csv")}
    assert sorted(rows.values()) == [0, 1]  # participants take consecutive rows of the square
    for who, order in orders.items():
        assert sorted(order) == keys  # every condition once
        expected = trial_set_order(design.trial_sets, design.seed, rows[who])
        assert order == [s.key for s in expected]
    first, second = orders.values()
    assert all(a != b for a, b in zip(first, second, strict=True))  # no condition in the same position
    scheduled = [s for s in _rows(sim_export / "schedule.csv") if s["kind"] == SetKind.TRIAL.value]
    for who, order in orders.items():
        assert [s["key"] for s in scheduled if s["pseudonym"] == who] == order
