"""An unattended simulated study on MuJoCo Lift: 2 participants x 2 methods x 2 policies x 1
trial, through the REST API, the operator websocket and a real policy worker, then the export."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from server.core import episode_metadata as meta
from server.core.episode_reader import read_episode

pytest.importorskip("mujoco")


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8") as file:
        return list(csv.DictReader(file))


def test_simulated_study_runs_end_to_end(sim_export: Path, lift_policies: tuple[str, ...]) -> None:
    participants = _rows(sim_export / "participants.csv")
    assert [p["completed"] for p in participants] == ["true", "true"]
    trials = _rows(sim_export / "trials.csv")
    assert len(trials) == 2 * 2 * 2 and all(t["status"] == "complete" for t in trials)
    names = {spec.split("=", 1)[0] for spec in lift_policies}
    assert {t["policy"] for t in trials} == names  # both policies were served
    assert all(t["end_reason"] in ("done", "gave_up", "timeout") for t in trials)
    for trial in trials:
        episode = read_episode(sim_export / trial["episode_file"])
        assert episode.n_ticks > 0
        assert episode.header.metadata[meta.PARTICIPANT] == trial["pseudonym"]
        assert episode.header.metadata[meta.METHOD] == trial["method"] == episode.header.mode
        assert episode.header.metadata[meta.POLICY] == trial["policy"]
    scores = _rows(sim_export / "scores.csv")
    measures = {s["measure"] for s in scores}
    assert {"tlx_weighted", "tlx_raw", "likert:smoothness"} <= measures
    assert all(0 <= float(s["value"]) <= 100 for s in scores if s["measure"].startswith("tlx"))


def test_the_worker_served_each_sets_checkpoint(sim_export: Path, lift_policies: tuple[str, ...]) -> None:
    """The station's policy was hot-loaded between sets: the worker's log has a load of each."""
    log = (sim_export.parent / "worker.log").read_text(encoding="utf-8", errors="replace")
    loads = [line for line in log.splitlines() if "loaded checkpoint" in line]
    for spec in lift_policies:
        path = str(Path(spec.split("=", 1)[1]).resolve())
        assert any(line.rstrip().endswith(path) for line in loads), (path, loads)
