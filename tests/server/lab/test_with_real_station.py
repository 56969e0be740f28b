"""The lab routers inside the real app (``server.lab.app.create_app``) with a real-time Station on the
fake adapter: episodes started over REST are recorded by the real recorder, indexed through the
station's listener, labelled and exported."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from fastapi.testclient import TestClient

from robot_adapters.fake import FakeAdapter
from server.core.episode_reader import read_episode
from server.lab.app import create_app
from server.station.loop_types import TickObserver
from server.station.settings import ServerSettings, StationConfig
from server.station.station import Station
from tests.server.fakes import ScriptedPolicy
from tests.server.lab.conftest import STAFF_TOKEN, ok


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


def _wait(predicate: Any, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def test_collect_label_and_export_on_a_real_station(real: tuple[TestClient, Station], tmp_path: Path) -> None:
    client, station = real
    experiment = ok(
        client.post(
            "/api/experiments",
            json={
                "name": "real",
                "task": "reach",
                "n_subtasks": 2,
                "methods": [{"mode": "hg_dagger"}, {"mode": "blendagger"}],
            },
        ),
        201,
    )
    checkpoint = ok(client.post("/api/checkpoints", json={"path": "base"}), 201)
    lineage_id = experiment["lineages"][0]["id"]
    round_ = ok(
        client.post(f"/api/lineages/{lineage_id}/rounds", json={"checkpoint_in_id": checkpoint["id"]}), 201
    )

    started = ok(client.post(f"/api/rounds/{round_['id']}/episodes", json={"seed": 3}), 201)
    assert station.loop.mode.name == "hg_dagger" and station.episode_running
    _wait(lambda: station.snapshot().tick > 15)
    stopped = ok(client.post(f"/api/episodes/{started['id']}/stop"))
    assert stopped["status"] == "complete" and stopped["n_ticks"] > 0 and stopped["has_file"]
    assert client.post(f"/api/episodes/{started['id']}/stop").status_code == 409
    station.sync_recorder()
    episode = read_episode(station.recorder.path_for(started["id"]))
    assert episode.footer is not None and episode.n_ticks == stopped["n_ticks"]
    assert episode.header.metadata["round_id"] == round_["id"] and episode.header.mode == "hg_dagger"

    discarded = ok(client.post(f"/api/rounds/{round_['id']}/episodes", json={"seed": 4}), 201)
    _wait(lambda: station.snapshot().tick > 5)
    ok(client.post(f"/api/episodes/{discarded['id']}/discard"))
    station.sync_recorder()
    kept = read_episode(station.recorder.path_for(discarded["id"]))
    assert kept.footer is not None and kept.footer.reason == "discarded"
    assert ok(client.get(f"/api/episodes/{discarded['id']}"))["status"] == "discarded"

    ok(client.put(f"/api/episodes/{started['id']}/label", json={"success": True, "highest_subtask": 2}))
    response = client.get(f"/api/rounds/{round_['id']}/export.hdf5")
    assert response.status_code == 200
    out = tmp_path / "round.hdf5"
    out.write_bytes(response.content)
    with h5py.File(out, "r") as file:
        assert sorted(file["data"]) == ["demo_0"]
        demo = file["data"]["demo_0"]
        np.testing.assert_array_equal(demo["alpha"][()], episode.columns["alpha"])
        np.testing.assert_array_equal(demo["actions"][()], episode.columns["training_target"])
        assert bool(demo.attrs["success"]) and demo.attrs["highest_subtask"] == 2


def test_operator_started_episode_is_indexed(real: tuple[TestClient, Station]) -> None:
    client, station = real
    from server.core.episode_format import EpisodeSource

    station.start_episode(
        episode_id="from-page", task="reach", seed=1, source=EpisodeSource.COLLECTION, metadata={}
    )
    _wait(lambda: client.get("/api/episodes/from-page").status_code == 200)
    _wait(lambda: station.snapshot().tick > 5)
    station.stop_episode()
    station.sync_recorder()
    _wait(lambda: ok(client.get("/api/episodes/from-page"))["status"] == "complete")
    assert ok(client.get("/api/episodes/from-page"))["n_ticks"] > 0
