"""``/api/experiments``: one lineage per method, validation and the order of calls."""

from __future__ import annotations

import json

from fastapi.testclient import TestClient

from server.core.arbitration import MODE_FROM_NAME
from tests.server.lab.conftest import new_round, ok


def test_create_list_update_delete(client: TestClient) -> None:
    methods = [{"mode": name} for name in sorted(MODE_FROM_NAME)] + [
        {"mode": "hg_dagger", "training_target": "human"}
    ]
    created = ok(
        client.post("/api/experiments", json={"name": "ablations", "task": "lift", "methods": methods}), 201
    )
    assert len(created["lineages"]) == len(MODE_FROM_NAME) + 1 and created["n_subtasks"] == 1
    assert {(lin["mode"], lin["training_target"]) for lin in created["lineages"]} >= {
        ("hg_dagger", "blended"),
        ("hg_dagger", "human"),
        ("without_uncertainty", "blended"),
    }
    experiment_id = created["id"]
    assert [e["id"] for e in ok(client.get("/api/experiments"))] == [experiment_id]
    assert ok(client.get(f"/api/experiments/{experiment_id}"))["name"] == "ablations"

    updated = ok(
        client.patch(
            f"/api/experiments/{experiment_id}",
            json={
                "name": "renamed",
                "config": {"demo_dirs": ["/demos"]},
                "add_methods": [{"mode": "teleop", "training_target": "human"}],
            },
        )
    )
    assert updated["name"] == "renamed" and updated["config"] == {"demo_dirs": ["/demos"]}
    assert len(updated["lineages"]) == len(created["lineages"]) + 1
    again = client.patch(
        f"/api/experiments/{experiment_id}",
        json={"add_methods": [{"mode": "teleop", "training_target": "human"}]},
    )
    assert again.status_code == 409 and "already has teleop/human" in again.text

    ok(client.delete(f"/api/experiments/{experiment_id}"), 204)
    assert client.get(f"/api/experiments/{experiment_id}").status_code == 404


def test_validation_errors(client: TestClient) -> None:
    unknown = client.post(
        "/api/experiments", json={"name": "x", "task": "lift", "methods": [{"mode": "magic"}]}
    )
    assert unknown.status_code == 422 and "blendagger" in unknown.text and "valid:" in unknown.text
    bad_bodies = [
        {"name": "x", "task": "lift", "methods": []},
        {"name": "", "task": "lift", "methods": [{"mode": "blendagger"}]},
        {"name": "x", "task": "lift", "methods": [{"mode": "blendagger"}, {"mode": "blendagger"}]},
        {"name": "x", "task": "lift", "methods": [{"mode": "blendagger", "training_target": "policy"}]},
        {"name": "x", "task": "lift", "n_subtasks": 0, "methods": [{"mode": "blendagger"}]},
        {"name": "x", "task": "lift", "methods": [{"mode": "blendagger"}], "extra": 1},
        {"task": "lift", "methods": [{"mode": "blendagger"}]},
    ]
    for body in bad_bodies:
        assert client.post("/api/experiments", json=body).status_code == 422, body
    assert client.get("/api/experiments/abc").status_code == 422
    body = {"name": "dup", "task": "lift", "methods": [{"mode": "blendagger"}]}
    ok(client.post("/api/experiments", json=body), 201)
    duplicate = client.post("/api/experiments", json=body)
    assert duplicate.status_code == 409 and "already exists" in duplicate.text
    other = ok(client.post("/api/experiments", json={**body, "name": "other"}), 201)
    assert client.patch(f"/api/experiments/{other['id']}", json={"name": "dup"}).status_code == 409


def test_experiment_with_rounds_is_kept(client: TestClient) -> None:
    setup = new_round(client)
    kept = client.delete(f"/api/experiments/{setup['experiment']['id']}")
    assert kept.status_code == 409 and "kept with its data" in kept.text
    assert client.get(f"/api/experiments/{setup['experiment']['id']}").status_code == 200


def test_free_form_json_must_be_finite_and_small(client: TestClient) -> None:
    body = {"name": "x", "task": "lift", "methods": [{"mode": "blendagger"}]}
    for config in ({"gain": float("nan")}, {"nested": [1.0, {"x": float("inf")}]}, {"blob": "x" * 70_000}):
        response = client.post(
            "/api/experiments",
            content=json.dumps({**body, "config": config}),
            headers={"content-type": "application/json"},
        )
        assert response.status_code == 422, config
    round_id = new_round(client)["round"]["id"]
    bad = client.post(
        f"/api/rounds/{round_id}/episodes",
        content=b'{"metadata": {"x": NaN}}',
        headers={"content-type": "application/json"},
    )
    assert bad.status_code == 422 and "finite" in bad.text
