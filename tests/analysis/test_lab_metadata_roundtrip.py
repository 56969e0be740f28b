"""Episodes recorded through the lab's REST API keep their round, lineage and participant through
``blendagger analyze``: the real app (``server.lab.app.create_app``) with a real-time Station on
the fake adapter records the files, the analysis CLI reads them back."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from robot_adapters.fake import FakeAdapter
from server.analysis.episode_metrics import compute_episode_metrics
from server.analysis.pipeline import load_episodes
from server.cli.main import main
from server.core import episode_metadata as meta
from server.core.episode_format import EpisodeFooter, EpisodeSource
from server.core.episode_reader import read_episode
from server.lab.app import create_app
from server.lab.context import LabConfig, LabContext
from server.station.loop_types import TickObserver
from server.station.settings import ServerSettings, StationConfig
from server.station.station import Station
from tests.analysis.synthetic import arbitrated_columns, header, write_columns
from tests.server.fakes import ScriptedPolicy
from tests.server.lab.conftest import STAFF_TOKEN, TARGETS, make_app, new_round, ok
from tests.server.lab.standins import StandInStation


@pytest.fixture
def real(tmp_path: Path) -> Iterator[tuple[TestClient, Station]]:
    holder: list[Station] = []

    def factory(observer: TickObserver) -> Station:
        station = Station(
            StationConfig(recorder_dir=tmp_path / "episodes"),
            FakeAdapter(),
            ScriptedPolicy(),
            observer=observer,
        )
        holder.append(station)
        return station

    settings = ServerSettings(var_dir=tmp_path / "var", staff_token=STAFF_TOKEN)
    with TestClient(
        create_app(settings, factory), headers={"Authorization": f"Bearer {STAFF_TOKEN}"}
    ) as client:
        yield client, holder[0]


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    """The lab routers with a stand-in station and the test job targets (rollouts on the fake
    adapter), as ``tests/server/lab/conftest.py`` builds them."""
    config = LabConfig(
        var_dir=tmp_path / "var",
        staff_token=STAFF_TOKEN,
        fine_tune_target=f"{TARGETS}:fake_fine_tune",
        evaluate_target=f"{TARGETS}:fake_evaluate",
        job_idle_priority=False,
        checkpoint_roots=(tmp_path / "var" / "checkpoints", tmp_path),
    )
    lab = LabContext.open(config)
    try:
        app = make_app(lab, StandInStation(tmp_path / "episodes"))
        with TestClient(app, headers={"Authorization": f"Bearer {STAFF_TOKEN}"}) as test_client:
            yield test_client
    finally:
        lab.close()


def _wait(predicate: Callable[[], bool], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def test_rest_episodes_keep_round_and_participant_through_analyze(
    real: tuple[TestClient, Station], tmp_path: Path
) -> None:
    client, station = real
    experiment = ok(
        client.post(
            "/api/experiments",
            json={
                "name": "roundtrip",
                "task": "reach",
                "n_subtasks": 1,
                "methods": [{"mode": "blendagger"}, {"mode": "hg_dagger"}],
            },
        ),
        201,
    )
    checkpoint = ok(client.post("/api/checkpoints", json={"path": "base"}), 201)
    links = {
        label: ok(client.post("/api/sessions", json={"label": label}), 201)["id"] for label in ("P01", "P02")
    }
    recorded: dict[str, tuple[str, str]] = {}  # episode id -> (participant, lineage id)
    for lineage in experiment["lineages"]:
        round_ = ok(
            client.post(f"/api/lineages/{lineage['id']}/rounds", json={"checkpoint_in_id": checkpoint["id"]}),
            201,
        )
        for seed, (label, link) in enumerate(links.items()):
            body = {"seed": seed, "operator_session_id": link}
            started = ok(client.post(f"/api/rounds/{round_['id']}/episodes", json=body), 201)
            _wait(lambda: station.snapshot().tick > 8)
            ok(client.post(f"/api/episodes/{started['id']}/stop"))
            recorded[started["id"]] = (label, str(lineage["id"]))
    station.sync_recorder()

    header_metadata = read_episode(station.recorder.path_for(next(iter(recorded)))).header.metadata
    assert header_metadata[meta.ROUND] == 1  # the lab's round index 0 is the analysis' round 1
    assert header_metadata[meta.PARTICIPANT] == "P01" and header_metadata[meta.OPERATOR] == "P01"

    out = tmp_path / "report"
    argv = ["analyze", "--episodes", str(tmp_path / "episodes"), "--out", str(out), "--block", "participant"]
    assert main(argv) == 0
    records = {r["episode_id"]: r for r in json.loads((out / "results.json").read_text())["episodes"]}
    assert set(records) == set(recorded)
    for episode_id, (participant, lineage_id) in recorded.items():
        record = records[episode_id]
        assert (record["round"], record["participant"], record["lineage"]) == (1, participant, lineage_id)
        assert record["source"] == "collection"
    assert {r["method"] for r in records.values()} == {"blendagger", "hg_dagger"}
    assert "participant random" in (out / "report.md").read_text()


def test_legacy_lab_keys_are_still_understood(tmp_path: Path) -> None:
    """Files the lab API and the operator page wrote before the keys had one definition."""
    legacy = {"round_index": 1, "operator": "P09", "lineage_id": 4, "lineage_training_target": "human"}
    cols = arbitrated_columns(40, [(5, 15)], "blendagger")
    footer = EpisodeFooter(n_ticks=0, ended_unix_s=0.0, reason="stopped")
    head = header("legacy", EpisodeSource.COLLECTION, "blendagger", seed=3, metadata=legacy)
    write_columns(tmp_path, head, cols, footer)
    loaded = load_episodes([tmp_path], "robot0_joint_pos")
    assert len(loaded.episodes) == 1
    metrics = compute_episode_metrics(loaded.episodes[0])
    assert (metrics.round, metrics.participant, metrics.lineage) == (2, "P09", "4")
    assert metrics.method == "human_action_targets"


def test_lab_evaluation_rollouts_carry_round_and_method(client: TestClient, tmp_path: Path) -> None:
    """A round's evaluation (stand-in station, rollouts on the fake adapter): its episodes say
    which lineage's method and which round's checkpoint they evaluated, not just "autonomous"."""
    setup = new_round(client)
    round_id, checkpoint_id = setup["round"]["id"], setup["checkpoint"]["id"]  # the round's checkpoint in
    body = {"n_rollouts": 2, "seed": 5, "max_ticks": 100, "round_id": round_id}
    job = ok(client.post(f"/api/checkpoints/{checkpoint_id}/evaluate", json=body), 202)
    deadline = time.monotonic() + 120.0
    while (done := ok(client.get(f"/api/jobs/{job['id']}")))["status"] not in ("succeeded", "failed"):
        assert time.monotonic() < deadline, "the evaluation job did not finish"
        time.sleep(0.1)
    assert done["status"] == "succeeded", done["message"]
    paths = [Path(r["episode_path"]) for r in done["result"]["rollouts"]]
    assert len(paths) == 2
    out = tmp_path / "report"
    assert main(["analyze", "--episodes", str(paths[0].parent), "--out", str(out)]) == 0
    records = json.loads((out / "results.json").read_text())["episodes"]
    assert len(records) == 2
    for record in records:
        assert record["source"] == "evaluation" and record["method"] == "blendagger"
        assert record["round"] == 0  # round index 0's checkpoint in: the base policy
        assert record["lineage"] == str(setup["lineage"]["id"])
