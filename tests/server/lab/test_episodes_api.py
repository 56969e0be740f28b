"""Experiments, rounds and episodes over REST with a stand-in station that records real files."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_episode
from server.lab.context import LabContext
from server.lab.db import EpisodeRow, EpisodeStatus
from tests.server.lab.conftest import STAFF_TOKEN, collect, make_app, new_round, ok
from tests.server.lab.standins import StandInStation


def test_start_stop_label_discard_download(client: TestClient, station: StandInStation) -> None:
    setup = new_round(client)
    round_id = setup["round"]["id"]
    started = ok(
        client.post(f"/api/rounds/{round_id}/episodes", json={"seed": 7, "metadata": {"who": "P01"}}), 201
    )
    assert started["status"] == "running" and started["mode"] == "blendagger"
    assert station.modes_set == ["blendagger"]
    meta = station.started[0]["metadata"]
    assert (meta["round_id"], meta["who"], meta["training_target"]) == (round_id, "P01", "blended")
    assert (meta["round"], meta["lineage"]) == (1, str(setup["lineage"]["id"]))  # round index 0 -> round 1
    assert station.started[0]["seed"] == 7 and station.started[0]["task"] == "lift"

    # wrong order of calls: a second start while one runs, a label while running
    assert client.post(f"/api/rounds/{round_id}/episodes", json={}).status_code == 409
    assert (
        client.put(
            f"/api/episodes/{started['id']}/label", json={"success": True, "highest_subtask": 1}
        ).status_code
        == 409
    )
    assert client.get(f"/api/episodes/{started['id']}/file").status_code == 409

    stopped = ok(client.post(f"/api/episodes/{started['id']}/stop"))
    assert stopped["status"] == "complete" and stopped["n_ticks"] == 25 and stopped["has_file"]
    assert (stopped["success"], stopped["highest_subtask"]) == (True, 2)  # the station's measure
    assert client.post(f"/api/episodes/{started['id']}/stop").status_code == 409

    bad = client.put(f"/api/episodes/{started['id']}/label", json={"success": False, "highest_subtask": 3})
    assert bad.status_code == 422 and "0..2" in bad.text
    assert (
        client.put(
            f"/api/episodes/{started['id']}/label", json={"success": False, "highest_subtask": -1}
        ).status_code
        == 422
    )
    labelled = ok(
        client.put(f"/api/episodes/{started['id']}/label", json={"success": False, "highest_subtask": 1})
    )
    assert (labelled["success"], labelled["highest_subtask"]) == (False, 1)

    download = client.get(f"/api/episodes/{started['id']}/file")
    path = station.path_for(started["id"])
    assert download.status_code == 200 and download.content == path.read_bytes()

    discarded = ok(client.post(f"/api/episodes/{started['id']}/discard"))
    assert discarded["status"] == "discarded" and path.is_file()  # the file is kept
    assert read_episode(path).n_ticks == 25
    assert client.post(f"/api/episodes/{started['id']}/discard").status_code == 409


def test_discard_running_episode_keeps_file_with_discarded_footer(
    client: TestClient, station: StandInStation
) -> None:
    round_id = new_round(client)["round"]["id"]
    started = ok(client.post(f"/api/rounds/{round_id}/episodes", json={}), 201)
    discarded = ok(client.post(f"/api/episodes/{started['id']}/discard"))
    assert discarded["status"] == "discarded" and discarded["has_file"]
    episode = read_episode(station.path_for(started["id"]))
    assert episode.footer is not None and episode.footer.reason == "discarded" and episode.n_ticks == 25


def test_list_filters_and_unknown_ids(client: TestClient) -> None:
    round_id = new_round(client)["round"]["id"]
    episodes = collect(client, round_id, 3)
    ok(client.post(f"/api/episodes/{episodes[1]['id']}/discard"))
    ok(client.put(f"/api/episodes/{episodes[2]['id']}/label", json={"success": True, "highest_subtask": 2}))
    listed = ok(client.get("/api/episodes", params={"round_id": round_id}))
    assert [e["id"] for e in listed] == [e["id"] for e in episodes]
    assert [e["id"] for e in ok(client.get("/api/episodes", params={"status": "discarded"}))] == [
        episodes[1]["id"]
    ]
    assert len(ok(client.get("/api/episodes", params={"status": "complete", "source": "collection"}))) == 2
    assert client.get("/api/episodes", params={"status": "bogus"}).status_code == 422
    assert client.get("/api/episodes", params={"limit": 0}).status_code == 422
    for method, url in [
        ("get", "/api/episodes/nope"),
        ("post", "/api/episodes/nope/stop"),
        ("post", "/api/episodes/nope/discard"),
        ("get", "/api/rounds/999"),
        ("post", "/api/rounds/999/episodes"),
        ("get", "/api/lineages/999/rounds"),
        ("get", "/api/experiments/999"),
        ("get", "/api/jobs/999"),
        ("get", "/api/checkpoints/9"),
    ]:
        response = getattr(client, method)(url, **({"json": {}} if method == "post" else {}))
        assert response.status_code == 404, (url, response.text)
        assert "no " in response.json()["detail"]


def test_rounds_chain_and_detail(client: TestClient) -> None:
    setup = new_round(client)
    lineage_id, round_id = setup["lineage"]["id"], setup["round"]["id"]
    second_lineage = setup["experiment"]["lineages"][1]["id"]
    missing = client.post(f"/api/lineages/{second_lineage}/rounds", json={})
    assert missing.status_code == 422 and "checkpoint_in_id" in missing.text
    assert (
        client.post(f"/api/lineages/{second_lineage}/rounds", json={"checkpoint_in_id": 99}).status_code
        == 404
    )
    early = client.post(f"/api/lineages/{lineage_id}/rounds", json={})
    assert early.status_code == 409 and "fine-tune" in early.text
    episodes = collect(client, round_id, 2)
    detail = ok(client.get(f"/api/rounds/{round_id}"))
    assert [e["id"] for e in detail["episodes"]] == [e["id"] for e in episodes]
    assert detail["checkpoint_in"]["id"] == setup["checkpoint"]["id"] and detail["checkpoint_out"] is None
    assert detail["status"] == "collecting" and detail["fine_tune_job"] is None
    assert [r["id"] for r in ok(client.get(f"/api/lineages/{lineage_id}/rounds"))] == [round_id]


def test_station_refusal_and_absence(client: TestClient, station: StandInStation, lab: LabContext) -> None:
    round_id = new_round(client)["round"]["id"]
    station.refuse_start = "the robot is in emergency stop; clear it first"
    refused = client.post(f"/api/rounds/{round_id}/episodes", json={})
    assert refused.status_code == 409 and "emergency stop" in refused.text
    assert ok(client.get("/api/episodes")) == []  # no row left behind
    with TestClient(make_app(lab, None), headers={"Authorization": f"Bearer {STAFF_TOKEN}"}) as bare:
        assert bare.post(f"/api/rounds/{round_id}/episodes", json={}).status_code == 503


def test_bad_bodies_are_422(client: TestClient) -> None:
    round_id = new_round(client)["round"]["id"]
    for body in ({"seed": -1}, {"seed": "x"}, {"unknown": 1}, {"operator_session_id": "x" * 40}):
        assert client.post(f"/api/rounds/{round_id}/episodes", json=body).status_code == 422, body
    assert (
        client.post(f"/api/rounds/{round_id}/episodes", json={"operator_session_id": "missing"}).status_code
        == 404
    )
    assert client.post(f"/api/rounds/{round_id}/episodes", content=b"{not json").status_code == 422


def test_operator_session_attached_to_episode(client: TestClient) -> None:
    round_id = new_round(client)["round"]["id"]
    link = ok(client.post("/api/sessions", json={"ttl_s": 60, "label": "P02"}), 201)
    episode = ok(
        client.post(f"/api/rounds/{round_id}/episodes", json={"operator_session_id": link["id"]}), 201
    )
    assert episode["operator_session_id"] == link["id"]
    ok(client.post(f"/api/episodes/{episode['id']}/stop"))
    ok(client.delete(f"/api/sessions/{link['id']}"))
    revoked = client.post(f"/api/rounds/{round_id}/episodes", json={"operator_session_id": link["id"]})
    assert revoked.status_code == 409 and "revoked" in revoked.text


def test_station_events_index_operator_started_and_crashed_episodes(
    client: TestClient, station: StandInStation, lab: LabContext, tmp_path: Path
) -> None:
    round_id = new_round(client)["round"]["id"]
    # an operator starts an episode from the page (not through REST): the listener indexes it
    station.start_episode(
        episode_id="op-1",
        task="lift",
        seed=1,
        source=EpisodeSource.COLLECTION,
        metadata={"round_id": round_id},
    )
    assert lab.indexer.drain()  # events are applied on the indexer thread, never the recorder's
    row = ok(client.get("/api/episodes/op-1"))
    assert row["status"] == "running" and row["round_id"] == round_id
    station.stop_episode()
    assert lab.indexer.drain()
    assert ok(client.get("/api/episodes/op-1"))["status"] == "complete"
    assert ok(client.get("/api/episodes/op-1"))["n_ticks"] == 25

    # a crash mid-episode: on restart the row is marked interrupted and its flushed ticks count
    started = ok(client.post(f"/api/rounds/{round_id}/episodes", json={}), 201)
    path = station.crash()
    reopened = LabContext.open(lab.config)
    try:
        with reopened.db.session() as session:
            crashed = session.get(EpisodeRow, started["id"])
            assert crashed is not None
            assert crashed.status == EpisodeStatus.INTERRUPTED and crashed.end_reason == "server restarted"
            assert crashed.n_ticks == 25 and crashed.path == str(path)
    finally:
        reopened.close()
