"""The busy rule's grace period, trial timeouts, and what a participant token cannot open."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from server.core.protocol import ErrorCode, ErrorMessage, decode
from tests.study.conftest import CONSENT, STAFF, add, bearer, new_study, ok


def ready(client: TestClient, token: str) -> dict[str, str]:
    me = bearer(token)
    ok(client.post("/api/participant/consent", json=CONSENT, headers=me))
    ok(client.post("/api/participant/device", json={"device": "keyboard"}, headers=me))
    return me


def test_station_is_freed_after_the_holder_is_away_past_the_grace(client: TestClient) -> None:
    study = new_study(client, practice={"device_practice": True, "teleop_trials": 0, "trials_per_method": 0})
    first = ready(client, add(client, study["id"], "P01")["token"])
    second = ready(client, add(client, study["id"], "P02")["token"])
    ok(client.post("/api/participant/session", headers=first))
    assert client.post("/api/participant/session", headers=second).status_code == 409
    client.app.state.study.busy_grace_s = 0.0  # type: ignore[attr-defined]  # the holder is now "away"
    ok(client.post("/api/participant/session", headers=second))
    client.app.state.study.busy_grace_s = 90.0  # type: ignore[attr-defined]
    busy = client.post("/api/participant/session", headers=first)  # back too late: now it is busy for them
    assert busy.status_code == 409 and busy.json()["detail"]["code"] == "station_busy"


def test_a_trial_past_its_timeout_is_stopped_by_the_server(client: TestClient) -> None:
    study = new_study(
        client,
        trial_timeout_s=0.5,
        practice={"device_practice": False, "teleop_trials": 1, "trials_per_method": 0},
    )
    me = ready(client, add(client, study["id"], "P01")["token"])
    trial = ok(client.post("/api/participant/trials", headers=me), 201)
    time.sleep(1.0)
    state = ok(client.get("/api/participant/state", headers=me))
    assert state["trial"] is None and state["set"]["kind"] == "trial"
    trials = ok(client.get(f"/api/studies/{study['id']}/trials", headers=STAFF))
    assert trials[0]["id"] == trial["id"] and trials[0]["end_reason"] == "timeout"
    assert trials[0]["status"] == "complete"


def test_participant_token_opens_no_operator_socket_and_only_its_trials(client: TestClient) -> None:
    study = new_study(client, practice={"device_practice": False, "teleop_trials": 1, "trials_per_method": 0})
    token = add(client, study["id"], "P01")["token"]
    me = ready(client, token)
    with client.websocket_connect(f"/ws/operator?token={token}") as ws:
        refused = decode(ws.receive_bytes())
        assert isinstance(refused, ErrorMessage) and refused.code is ErrorCode.UNAUTHORIZED
        with pytest.raises(WebSocketDisconnect):
            ws.receive_bytes()
    other = ready(client, add(client, study["id"], "P02")["token"])
    trial = ok(client.post("/api/participant/trials", headers=me), 201)
    stop = client.post(f"/api/participant/trials/{trial['id']}/stop", json={"outcome": "done"}, headers=other)
    assert stop.status_code == 404  # another participant's trial does not exist for them
    assert (
        client.post("/api/participant/trials/1/stop", json={"outcome": "won"}, headers=me).status_code == 422
    )
    assert client.get("/api/participant/state", headers=bearer("not-a-token-at-all")).status_code == 401
    assert client.get("/api/participant/state").status_code == 401


def test_new_link_replaces_the_old_token(client: TestClient) -> None:
    study = new_study(client)
    created = add(client, study["id"], "P01")
    renewed = ok(client.post(f"/api/participants/{created['id']}/link", headers=STAFF))
    assert client.get("/api/participant/state", headers=bearer(created["token"])).status_code == 401
    assert ok(client.get("/api/participant/state", headers=bearer(renewed["token"])))["pseudonym"] == "P01"
    assert (
        client.post(
            f"/api/studies/{study['id']}/participants", json={"pseudonym": "P01"}, headers=STAFF
        ).status_code
        == 409
    )
    assert (
        client.post(
            f"/api/studies/{study['id']}/participants", json={"pseudonym": "a b"}, headers=STAFF
        ).status_code
        == 422
    )


def test_station_switches_mode_and_policy_between_sets(client: TestClient) -> None:
    from server.lab.worker_loader import WorkerCheckpointLoader
    from tests.fuzz.scripted_worker import LoadOnlyWorker

    app = client.app
    with LoadOnlyWorker() as worker:
        app.state.lab.checkpoint_loader = WorkerCheckpointLoader(worker.url, timeout_s=5)  # type: ignore[attr-defined]
        base = ok(client.post("/api/checkpoints", json={"path": "base"}, headers=STAFF), 201)
        tuned = ok(client.post("/api/checkpoints", json={"path": "tuned"}, headers=STAFF), 201)
        policies = [
            {"label": "base", "checkpoint_id": base["id"]},
            {"label": "tuned", "checkpoint_id": tuned["id"]},
        ]
        study = new_study(
            client,
            methods=["hg_dagger"],
            policies=policies,
            practice={"device_practice": False, "teleop_trials": 0, "trials_per_method": 0},
            questionnaire={
                "tlx": False,
                "likert_scales": [],
                "items": [{"id": "ease", "text": "Easy", "max": 5}],
            },
        )
        me = ready(client, add(client, study["id"], "P01")["token"])
        schedule = ok(client.get("/api/participants/1/schedule", headers=STAFF))
        modes, loaded = [], []
        for _ in schedule:
            trial = ok(client.post("/api/participant/trials", headers=me), 201)
            modes.append(app.state.station.snapshot().mode)  # type: ignore[attr-defined]
            loaded.append(worker.loaded[-1])
            ok(
                client.post(
                    f"/api/participant/trials/{trial['id']}/stop", json={"outcome": "done"}, headers=me
                )
            )
            ok(client.post("/api/participant/questionnaire", json={"items": {"ease": 4}}, headers=me))
        assert modes == ["hg_dagger", "hg_dagger"]  # the station default is blendagger
        expected = [s["policy"] for s in schedule]  # the Latin-square order of the two policies
        assert [p.rsplit("/", 1)[-1] for p in loaded] == expected
        assert len(worker.loaded) == 2  # loaded once per change, not per trial
