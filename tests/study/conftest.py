"""A real app (fake adapter, scripted policy) with the study API, and study helpers."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from robot_adapters.fake import FakeAdapter
from server.lab.app import create_app
from server.station.loop_types import TickObserver
from server.station.settings import ServerSettings, StationConfig
from server.station.station import Station
from tests.server.fakes import ScriptedPolicy

STAFF_TOKEN = "staff-token-for-study-tests-0123456789"
STAFF = {"Authorization": f"Bearer {STAFF_TOKEN}"}


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    def factory(observer: TickObserver) -> Station:
        config = StationConfig(recorder_dir=tmp_path / "episodes")
        return Station(config, FakeAdapter(), ScriptedPolicy(), observer=observer)

    app = create_app(ServerSettings(var_dir=tmp_path, staff_token=STAFF_TOKEN, scene_view=False), factory)
    with TestClient(app) as test_client:
        yield test_client


def ok(response: Any, code: int = 200) -> Any:
    assert response.status_code == code, (response.status_code, response.text)
    return response.json()


def design(**override: Any) -> dict[str, Any]:
    body: dict[str, Any] = {
        "name": "pilot",
        "task": "lift",
        "methods": ["blendagger", "hg_dagger"],
        "policies": [{"label": "base"}],
        "trials_per_set": 1,
        "practice": {"device_practice": True, "teleop_trials": 1, "trials_per_method": 0},
        "blinded": True,
        "seed": 5,
        "trial_timeout_s": 60.0,
        "consent_text": "I agree.",
        "consent_version": "v2",
    }
    body.update(override)
    return body


def new_study(client: TestClient, **override: Any) -> dict[str, Any]:
    created: dict[str, Any] = ok(client.post("/api/studies", json=design(**override), headers=STAFF), 201)
    return created


def add(client: TestClient, study_id: int, pseudonym: str) -> dict[str, Any]:
    url = f"/api/studies/{study_id}/participants"
    created: dict[str, Any] = ok(client.post(url, json={"pseudonym": pseudonym}, headers=STAFF), 201)
    return created


CONSENT: dict[str, Any] = {
    "consent_version": "v2",
    "agree": True,
    "demographics": {"age": 30, "gender": "female", "robotics_experience": 2, "arm_control_experience": 1},
}


def tlx_answers() -> dict[str, Any]:
    from server.analysis.questionnaires import TLX_IDS, TLX_PAIRS

    likert = {f"{s}_{i}": 4 for s in ("knew_when", "willing", "helped", "smoothness") for i in (1, 2, 3)}
    return {
        "tlx": {
            "ratings": dict.fromkeys(TLX_IDS, 50),
            "pairwise": [{"pair": [a, b], "chosen": a} for a, b in TLX_PAIRS],
        },
        "likert": likert,
    }


@pytest.fixture(scope="session")
def lift_policies(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, ...]:
    """Two tiny cpu-small Lift checkpoints (2 scripted demos, 2 steps, two seeds) as
    ``--policy NAME=CHECKPOINT`` specs of ``blendagger study-sim``."""
    pytest.importorskip("mujoco")
    pytest.importorskip("torch")
    from policy_worker.training import base_config, train_policy
    from robot_adapters.demos import record_demos

    root = tmp_path_factory.mktemp("lift-policies")
    demos = root / "demos"
    record_demos("lift", 2, demos, seed=0)
    specs = []
    for seed, name in ((1, "tiny1"), (2, "tiny2")):
        config = base_config(
            "cpu-small", (demos,), root / name, num_steps=2, seed=seed, progress=False, torch_threads=1
        )
        specs.append(f"{name}={train_policy(config)}")
    return tuple(specs)


@pytest.fixture(scope="session")
def sim_export(tmp_path_factory: pytest.TempPathFactory, lift_policies: tuple[str, ...]) -> Path:
    """``blendagger study-sim``: 2 participants x 2 methods x 2 policies x 1 trial on Lift, served
    by a real policy worker that hot-loads each set's checkpoint."""
    import os

    from server.cli.study_cmd import StudySimCommand, run_study_sim

    os.environ.setdefault("MUJOCO_GL", "egl")
    out = tmp_path_factory.mktemp("study-sim")
    command = StudySimCommand(
        out=out / "lab", participants=2, policy=lift_policies, cache_dir=out / "cache", trial_s=3.0, seed=3
    )
    return run_study_sim(command)
