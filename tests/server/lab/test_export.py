"""HDF5 export read back with h5py and compared with ``read_episode``."""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.core.episode_format import COLUMN_NAMES, EpisodeSource
from server.core.episode_reader import read_episode
from server.interop.robomimic_hdf5 import robomimic_obs_key
from server.lab.context import LabContext
from server.lab.db import EpisodeRow, EpisodeStatus, Round, fetch
from server.lab.export_hdf5 import EpisodeLabels, ExportError, export_episodes
from server.lab.round_jobs import aggregated_episodes
from tests.server.lab.conftest import collect, new_round, ok
from tests.server.lab.standins import StandInStation, write_synthetic_episode


def _check_demo(demo: h5py.Group, path: Path, success: bool) -> None:
    episode = read_episode(path)
    n = episode.n_ticks
    assert demo.attrs["num_samples"] == n and demo.attrs["episode_id"] == episode.header.episode_id
    for key, values in episode.observation.items():
        key = robomimic_obs_key(key)  # noqa: PLW2901 - robomimic's name ("object-state" -> "object")
        np.testing.assert_array_equal(demo["obs"][key][()], values)
        np.testing.assert_array_equal(demo["next_obs"][key][:-1], values[1:])
        np.testing.assert_array_equal(demo["next_obs"][key][-1], values[-1])
    np.testing.assert_array_equal(demo["actions"][()], episode.columns["training_target"])
    for column in COLUMN_NAMES:
        np.testing.assert_array_equal(demo[column][()], episode.columns[column])
        assert demo[column].dtype == episode.columns[column].dtype
    assert demo["alpha"].shape == (n, 3) and demo["intervening"].dtype == np.bool_
    dones, rewards = demo["dones"][()], demo["rewards"][()]
    assert dones.tolist() == [0] * (n - 1) + [1]
    assert rewards.tolist() == [0.0] * (n - 1) + [1.0 if success else 0.0]
    assert bool(demo.attrs["success"]) is success


def test_export_episodes_layout(tmp_path: Path) -> None:
    complete = write_synthetic_episode(tmp_path / "a.episode", 40, seed=1, success=True)
    cut = write_synthetic_episode(tmp_path / "b.episode", 12, seed=2, reason=None)  # interrupted
    demo = write_synthetic_episode(tmp_path / "c.episode", 7, seed=3, source=EpisodeSource.DEMO)
    out = tmp_path / "out" / "x.hdf5"
    export_episodes(
        [
            (read_episode(complete), EpisodeLabels()),
            (read_episode(cut), EpisodeLabels(success=False, highest_subtask=1)),
            (read_episode(demo), EpisodeLabels(success=True, highest_subtask=2, round_id=4)),
        ],
        out,
        {"experiment": "e", "methods": ["blendagger"]},
    )
    with h5py.File(out, "r") as file:
        data = file["data"]
        assert data.attrs["total"] == 59 and data.attrs["n_demos"] == 3
        assert json.loads(data.attrs["env_args"])["env_name"] == "lift"
        assert data.attrs["experiment"] == "e" and json.loads(data.attrs["methods"]) == ["blendagger"]
        _check_demo(data["demo_0"], complete, success=True)  # from the footer
        _check_demo(data["demo_1"], cut, success=False)
        _check_demo(data["demo_2"], demo, success=True)  # the database label wins
        assert bool(data["demo_1"].attrs["interrupted"]) and data["demo_1"].attrs["highest_subtask"] == 1
        assert data["demo_2"].attrs["round_id"] == 4 and data["demo_0"].attrs["highest_subtask"] == -1
        assert sorted(file["mask"]) == ["source_collection", "source_demo", "successful", "train", "valid"]
        assert [n.decode() for n in file["mask"]["successful"][()]] == ["demo_0", "demo_2"]
    assert [p.name for p in out.parent.iterdir()] == ["x.hdf5"]  # no temporary left behind


def test_export_round_and_experiment_over_rest(
    client: TestClient, station: StandInStation, tmp_path: Path
) -> None:
    setup = new_round(client)
    round_id = setup["round"]["id"]
    empty = client.get(f"/api/rounds/{round_id}/export.hdf5")
    assert empty.status_code == 409 and "no complete" in empty.text
    episodes = collect(client, round_id, 3)
    ok(client.post(f"/api/episodes/{episodes[1]['id']}/discard"))
    ok(client.put(f"/api/episodes/{episodes[2]['id']}/label", json={"success": False, "highest_subtask": 1}))
    response = client.get(f"/api/rounds/{round_id}/export.hdf5")
    assert response.status_code == 200 and response.headers["content-type"] == "application/x-hdf5"
    local = tmp_path / "round.hdf5"
    local.write_bytes(response.content)
    with h5py.File(local, "r") as file:
        demos = file["data"]
        assert sorted(demos) == ["demo_0", "demo_1"]  # the discarded episode is left out
        assert demos.attrs["lineage_mode"] == "blendagger" and demos.attrs["round_index"] == 0
        _check_demo(demos["demo_0"], station.path_for(episodes[0]["id"]), success=True)
        _check_demo(demos["demo_1"], station.path_for(episodes[2]["id"]), success=False)
    experiment_id = setup["experiment"]["id"]
    whole = client.get(f"/api/experiments/{experiment_id}/export.hdf5")
    assert whole.status_code == 200
    local.write_bytes(whole.content)
    with h5py.File(local, "r") as file:
        assert file["data"].attrs["n_demos"] == 2 and file["data"].attrs["experiment"] == "exp"
    assert client.get("/api/rounds/999/export.hdf5").status_code == 404


def test_a_failed_episode_is_exported_and_trained_on(
    client: TestClient, station: StandInStation, lab: LabContext
) -> None:
    """An episode the recorder stopped keeps every tick written before the failure: nothing
    recorded is lost from the export or from the next fine-tune's data."""
    setup = new_round(client)
    round_id = setup["round"]["id"]
    episodes = collect(client, round_id, 2)
    deadline = time.monotonic() + 10.0  # the indexer thread applies the station's stop events
    while any(client.get(f"/api/episodes/{e['id']}").json()["status"] != "complete" for e in episodes):
        assert time.monotonic() < deadline, "episode rows never completed"
        time.sleep(0.02)
    with lab.db.transaction() as session:
        fetch(session, EpisodeRow, episodes[1]["id"], "episode").status = EpisodeStatus.FAILED
    with lab.db.transaction() as session:
        trained = {row.id for row in aggregated_episodes(session, fetch(session, Round, round_id, "round"))}
    assert trained == {episodes[0]["id"], episodes[1]["id"]}
    response = client.get(f"/api/rounds/{round_id}/export.hdf5")
    assert response.status_code == 200
    with h5py.File(io.BytesIO(response.content), "r") as file:
        assert sorted(file["data"]) == ["demo_0", "demo_1"]
        assert file["data"]["demo_1"].attrs["status"] == "failed"


def test_export_refuses_nothing_and_missing_files(tmp_path: Path) -> None:
    from server.lab.db import EpisodeRow, EpisodeStatus
    from server.lab.export_hdf5 import export_episode_rows

    with pytest.raises(ExportError, match="no complete"):
        export_episode_rows([], tmp_path / "x.hdf5", {})
    row = EpisodeRow(
        id="gone", path=str(tmp_path / "gone.episode"), source="collection", status=EpisodeStatus.COMPLETE
    )
    with pytest.raises(ExportError, match="missing"):
        export_episode_rows([row], tmp_path / "x.hdf5", {})
