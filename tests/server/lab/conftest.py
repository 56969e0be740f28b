from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.lab.api import include_lab_routers
from server.lab.api.deps import get_optional_station
from server.lab.context import LabConfig, LabContext
from tests.server.lab.standins import StandInStation

STAFF_TOKEN = "staff-token-for-the-lab-tests-0123"
TARGETS = "tests.server.lab.job_targets"


@pytest.fixture
def lab_config(tmp_path: Path) -> LabConfig:
    return LabConfig(
        var_dir=tmp_path / "var",
        staff_token=STAFF_TOKEN,
        fine_tune_target=f"{TARGETS}:fake_fine_tune",
        evaluate_target=f"{TARGETS}:fake_evaluate",
        job_idle_priority=False,  # this CI machine is oversubscribed: SCHED_IDLE jobs could starve
        # tests train their base checkpoints under tmp_path; the default root comes first
        checkpoint_roots=(tmp_path / "var" / "checkpoints", tmp_path),
    )


@pytest.fixture
def lab(lab_config: LabConfig) -> Iterator[LabContext]:
    context = LabContext.open(lab_config)
    yield context
    context.close()


@pytest.fixture
def station(tmp_path: Path) -> StandInStation:
    return StandInStation(tmp_path / "episodes")


def make_app(lab: LabContext, station: StandInStation | None) -> FastAPI:
    app = FastAPI(title="blendagger lab (test)")
    include_lab_routers(app)
    app.state.lab = lab
    app.state.auth = lab.auth
    app.dependency_overrides[get_optional_station] = lambda: station
    if station is not None:
        lab.attach_station(station)
    return app


@pytest.fixture
def app(lab: LabContext, station: StandInStation) -> FastAPI:
    return make_app(lab, station)


@pytest.fixture
def client(app: FastAPI) -> Iterator[TestClient]:
    with TestClient(app, headers={"Authorization": f"Bearer {STAFF_TOKEN}"}) as test_client:
        yield test_client


def ok(response: Any, code: int = 200) -> Any:
    assert response.status_code == code, response.text
    return (
        response.json() if response.content and "json" in response.headers.get("content-type", "") else None
    )


def new_round(
    client: TestClient,
    name: str = "exp",
    methods: list[dict[str, str]] | None = None,
    n_subtasks: int = 2,
    config: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """An experiment, a base checkpoint and round 0 of its first lineage."""
    experiment = ok(
        client.post(
            "/api/experiments",
            json={
                "name": name,
                "task": "lift",
                "n_subtasks": n_subtasks,
                "config": config or {},
                "methods": methods or [{"mode": "blendagger"}, {"mode": "hg_dagger"}],
            },
        ),
        201,
    )
    checkpoint = ok(client.post("/api/checkpoints", json={"path": "base"}), 201)
    lineage = experiment["lineages"][0]
    round_ = ok(
        client.post(f"/api/lineages/{lineage['id']}/rounds", json={"checkpoint_in_id": checkpoint["id"]}), 201
    )
    return {"experiment": experiment, "checkpoint": checkpoint, "lineage": lineage, "round": round_}


def collect(client: TestClient, round_id: int, n: int, seed0: int = 0) -> list[dict[str, Any]]:
    episodes = []
    for i in range(n):
        episode = ok(client.post(f"/api/rounds/{round_id}/episodes", json={"seed": seed0 + i}), 201)
        episodes.append(ok(client.post(f"/api/episodes/{episode['id']}/stop")))
    return episodes
