"""The participant's path through the REST API on a real station, scoping, busy, resume, export."""

from __future__ import annotations

import csv
import re
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

from server.core import episode_metadata as meta
from server.core.episode_reader import read_episode
from tests.study.conftest import CONSENT, STAFF, add, bearer, new_study, ok, tlx_answers


def run_trial(client: TestClient, me: dict[str, str]) -> dict[str, Any]:
    trial = ok(client.post("/api/participant/trials", headers=me), 201)
    url = f"/api/participant/trials/{trial['id']}/stop"
    stopped: dict[str, Any] = ok(client.post(url, json={"outcome": "done"}, headers=me))
    return stopped


def test_whole_session_then_export(client: TestClient, tmp_path: Path) -> None:
    study = new_study(client)
    created = add(client, study["id"], "P01")
    me = bearer(created["token"])
    assert created["link"] == f"/study/{created['token']}"
    state = ok(client.get("/api/participant/state", headers=me))
    assert state["step"] == "consent" and state["consent"] == {"text": "I agree.", "version": "v2"}
    # wrong step order is a 409, bad values a 422
    assert client.post("/api/participant/trials", headers=me).status_code == 409
    assert (
        client.post(
            "/api/participant/consent", json={**CONSENT, "consent_version": "v1"}, headers=me
        ).status_code
        == 422
    )
    bad_age = {**CONSENT, "demographics": {**CONSENT["demographics"], "age": 7}}
    assert client.post("/api/participant/consent", json=bad_age, headers=me).status_code == 422
    assert ok(client.post("/api/participant/consent", json=CONSENT, headers=me))["step"] == "device_check"
    assert client.post("/api/participant/device", json={"device": "joystick"}, headers=me).status_code == 422
    assert (
        ok(client.post("/api/participant/device", json={"device": "keyboard"}, headers=me))["step"]
        == "practice"
    )
    link = ok(client.post("/api/participant/session", headers=me))
    assert link["ws_url"] == f"/ws/operator?token={link['token']}"
    with client.websocket_connect(link["ws_url"]) as ws:
        assert ws.receive_bytes()  # the operator websocket accepts the participant's session
    state = ok(client.post("/api/participant/practice/finish", headers=me))
    assert state["set"]["label"] == "Full teleoperation"
    run_trial(client, me)
    labels = []
    for _ in range(2):  # two trial sets, a questionnaire after each
        state = ok(client.get("/api/participant/state", headers=me))
        assert state["step"] == "trials"
        labels.append(state["set"]["label"])
        run_trial(client, me)
        assert ok(client.get("/api/participant/state", headers=me))["step"] == "questionnaire"
        spec = ok(client.get("/api/participant/questionnaire", headers=me))
        assert len(spec["tlx"]["pairs"]) == 15
        bad = tlx_answers()
        bad["likert"]["willing_1"] = 9
        assert client.post("/api/participant/questionnaire", json=bad, headers=me).status_code == 422
        state = ok(client.post("/api/participant/questionnaire", json=tlx_answers(), headers=me))
    assert state["step"] == "done"
    assert sorted(labels) == ["Method A, robot 1", "Method B, robot 1"]  # blinded: no method names
    exported = ok(client.post(f"/api/studies/{study['id']}/export", headers=STAFF))
    out = Path(exported["directory"])
    for name in ("study.json", "participants.csv", "schedule.csv", "trials.csv", "answers.csv", "scores.csv"):
        assert (out / name).is_file()
    trials = list(csv.DictReader((out / "trials.csv").open()))
    assert [t["kind"] for t in trials] == ["practice_teleop", "trial", "trial"]
    assert all(t["status"] == "complete" and (out / t["episode_file"]).is_file() for t in trials)
    episode = read_episode(out / trials[1]["episode_file"])
    md = episode.header.metadata
    assert md[meta.PARTICIPANT] == "P01" and md[meta.STUDY] == str(study["id"])
    assert md[meta.STUDY_SET] == int(trials[1]["study_set"]) and md[meta.TRIAL] == 0
    assert md[meta.METHOD] == trials[1]["method"]
    answers = list(csv.DictReader((out / "answers.csv").open()))
    assert len(answers) == 2 * (6 + 15 + 12)
    scores = {
        (r["study_set"], r["measure"]): float(r["value"]) for r in csv.DictReader((out / "scores.csv").open())
    }
    assert scores[(trials[1]["study_set"], "tlx_weighted")] == 50.0
    participants = list(csv.DictReader((out / "participants.csv").open()))
    assert participants[0]["age"] == "30" and participants[0]["completed"] == "true"


def test_participant_token_reaches_no_staff_route(client: TestClient) -> None:
    study = new_study(client)
    me = bearer(add(client, study["id"], "P01")["token"])
    other = add(client, study["id"], "P02")
    checked = 0
    paths = client.app.openapi()["paths"]  # type: ignore[attr-defined]  # every route the app serves
    for template, operations in paths.items():
        if template.startswith(("/api/participant/", "/study/")) or not template.startswith("/api/"):
            continue
        path = re.sub(r"\{[^}]+\}", "1", template)
        for method in operations:
            if client.request(method.upper(), path, json={}).status_code not in (401, 403):
                continue  # an open route (health, metrics, the 3D view's address): not staff
            response = client.request(method.upper(), path, headers=me, json={})
            assert response.status_code in (401, 403), (method, path, response.status_code)
            checked += 1
    assert checked > 30
    # The participant API answers about the token's participant only.
    assert ok(client.get("/api/participant/state", headers=me))["pseudonym"] == "P01"
    page = client.get(f"/study/{me['Authorization'].removeprefix('Bearer ')}")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert client.get("/api/participant/state", headers=STAFF).status_code == 401
    ok(client.post("/api/participant/consent", json=CONSENT, headers=bearer(other["token"])))
    assert ok(client.get("/api/participant/state", headers=me))["step"] == "consent"


def test_second_participant_gets_station_busy_and_the_first_resumes(client: TestClient) -> None:
    study = new_study(client, practice={"device_practice": False, "teleop_trials": 1, "trials_per_method": 0})
    first = bearer(add(client, study["id"], "P01")["token"])
    second = bearer(add(client, study["id"], "P02")["token"])
    for me in (first, second):
        ok(client.post("/api/participant/consent", json=CONSENT, headers=me))
        ok(client.post("/api/participant/device", json={"device": "gamepad"}, headers=me))
    ok(client.post("/api/participant/session", headers=first))
    trial = ok(client.post("/api/participant/trials", headers=first), 201)
    busy = client.post("/api/participant/session", headers=second)
    assert busy.status_code == 409 and busy.json()["detail"]["code"] == "station_busy"
    assert client.post("/api/participant/trials", headers=second).json()["detail"]["code"] == "station_busy"
    assert ok(client.get("/api/participant/state", headers=second))["station"]["busy"] is True
    # the first participant "leaves" and comes back: the same running trial is there
    state = ok(client.get("/api/participant/state", headers=first))
    assert state["trial"]["id"] == trial["id"] and state["station"]["busy"] is False
    live = ok(client.get(f"/api/studies/{study['id']}/live", headers=STAFF))
    assert live["station_holder"] == "P01" and live["trial"]["id"] == trial["id"]
    # staff discard it with a reason: it is redone
    discarded = ok(
        client.post(f"/api/trials/{trial['id']}/discard", json={"reason": "camera fell"}, headers=STAFF)
    )
    assert discarded["status"] == "discarded" and discarded["discard_reason"] == "camera fell"
    assert ok(client.get("/api/participant/state", headers=first))["set"]["trials_done"] == 0
    # exclusion releases the station
    ok(client.post("/api/participants/1/exclude", json={"reason": "withdrew"}, headers=STAFF))
    assert ok(client.get("/api/participant/state", headers=first))["step"] == "excluded"
    ok(client.post("/api/participant/session", headers=second))


def test_pause_resume_and_schedule_override(client: TestClient) -> None:
    study = new_study(client, policies=[{"label": "base"}, {"label": "round1"}])
    pid = add(client, study["id"], "P01")["id"]
    schedule = ok(client.get(f"/api/participants/{pid}/schedule", headers=STAFF))
    keys = [s["key"] for s in schedule if s["kind"] == "trial"]
    assert sorted(keys) == sorted(s["key"] for s in study["sets"])
    new = ok(client.put(f"/api/participants/{pid}/schedule", json={"order": keys[::-1]}, headers=STAFF))
    assert [s["key"] for s in new if s["kind"] == "trial"] == keys[::-1] and all(s["overridden"] for s in new)
    assert (
        client.put(f"/api/participants/{pid}/schedule", json={"order": keys[:1]}, headers=STAFF).status_code
        == 422
    )
    assert ok(client.post(f"/api/studies/{study['id']}/pause", headers=STAFF))["status"] == "paused"
    assert ok(client.post(f"/api/studies/{study['id']}/resume", headers=STAFF))["status"] == "active"


def test_bad_designs_are_refused(client: TestClient) -> None:
    overrides: list[dict[str, Any]] = [
        {"methods": ["teleop"]},
        {"methods": ["nope"]},
        {"methods": ["blendagger", "blendagger"]},
        {"trials_per_set": 0},
        {"policies": []},
        {"policies": [{"label": "base", "checkpoint_id": 999}]},
        {"questionnaire": {"likert_scales": ["mood"]}},
    ]
    for override in overrides:
        response = client.post("/api/studies", json={**new_design(), **override}, headers=STAFF)
        assert response.status_code in (404, 422), (override, response.text)
    assert client.get("/api/studies/0", headers=STAFF).status_code == 422
    assert client.get("/api/studies/99", headers=STAFF).status_code == 404


def new_design() -> dict[str, Any]:
    from tests.study.conftest import design

    return design()
