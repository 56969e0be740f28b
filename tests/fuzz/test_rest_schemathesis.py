"""Property-based fuzzing of the REST API from its own OpenAPI document (schemathesis).

The whole app (``server.lab.app.create_app``: station router, lab routers, exception handlers)
around a real station on the fake adapter with a scripted policy, called in-process through its
ASGI interface with the staff token. Every operation gets positive and negative (schema-violating)
examples; the checks are that no response is a server error and that documented responses match
their schema. Deterministic (``derandomize``) and sized for CI: ``EXAMPLES_PER_OPERATION`` examples
per operation, well under a minute on 2 CPUs. Jobs run a function that fails at once, so the
fuzzer never trains or rolls out anything; hot-loads go to a worker that only acknowledges them.
"""

from __future__ import annotations

import shutil
import tempfile
import uuid
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.python.asgi import ASGIClient
from schemathesis.specs.openapi.checks import response_schema_conformance

from robot_adapters.fake import FakeAdapter
from server.lab.app import create_app
from server.lab.worker_loader import WorkerCheckpointLoader
from server.station.loop_types import TickObserver
from server.station.settings import ServerSettings, StationConfig
from server.station.station import Station
from tests.fuzz.scripted_worker import LoadOnlyWorker
from tests.server.fakes import ScriptedPolicy

STAFF = "staff-token-for-the-fuzz-tests-0123"
AUTH = {"Authorization": f"Bearer {STAFF}"}
EXAMPLES_PER_OPERATION = 25
FAILING_JOB = "tests.server.lab.job_targets:fail_with_message"


def _app(var_dir: Path) -> FastAPI:
    def factory(observer: TickObserver) -> Station:
        config = StationConfig(recorder_dir=var_dir / "episodes")
        return Station(config, FakeAdapter(), ScriptedPolicy(), observer=observer)

    return create_app(ServerSettings(var_dir=var_dir, staff_token=STAFF), factory)


# The schema is read at collection (schemathesis' lazy fixture loader does not run on pytest 9),
# from the app object itself: ``from_asgi`` would start the app's lifespan for the whole session.
# The lifespan runs only inside the module's ``client`` fixture; calls go through an ASGI client
# that is never entered, so schemathesis starts no second lifespan.
# The var dir is made by the lifespan (not at collection) and removed after the module.
VAR_DIR = Path(tempfile.gettempdir()) / f"blendagger-fuzz-{uuid.uuid4().hex[:12]}" / "var"
APP = _app(VAR_DIR)
schema = schemathesis.openapi.from_dict(APP.openapi())
schema.app = APP


def _seed_rows(client: TestClient) -> None:
    """Row 1 of each table exists, so generated ids (which favour small values) reach the handlers."""
    methods = [{"mode": "blendagger"}, {"mode": "hg_dagger"}]
    experiment = {"name": "fuzz", "task": "lift", "n_subtasks": 2, "methods": methods}
    assert client.post("/api/experiments", json=experiment).status_code == 201
    assert client.post("/api/checkpoints", json={"path": "base"}).status_code == 201
    assert client.post("/api/lineages/1/rounds", json={"checkpoint_in_id": 1}).status_code == 201
    episode = client.post("/api/rounds/1/episodes", json={"seed": 1})
    assert episode.status_code == 201, episode.text
    assert client.post(f"/api/episodes/{episode.json()['id']}/stop").status_code == 200


@pytest.fixture(scope="module")
def client() -> Iterator[ASGIClient]:
    try:
        with TestClient(APP, headers=AUTH) as setup, LoadOnlyWorker() as worker:  # the lifespan
            lab = APP.state.lab
            lab.config = replace(lab.config, fine_tune_target=FAILING_JOB, evaluate_target=FAILING_JOB)
            lab.checkpoint_loader = WorkerCheckpointLoader(worker.url, timeout_s=5)
            _seed_rows(setup)
            yield ASGIClient(APP)
    finally:
        shutil.rmtree(VAR_DIR.parent, ignore_errors=True)


@schema.parametrize()
@settings(
    max_examples=EXAMPLES_PER_OPERATION,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=list(HealthCheck),
)
def test_no_server_errors_and_responses_match_the_schema(client: ASGIClient, case: Any) -> None:
    checks = [not_a_server_error, response_schema_conformance]
    case.call_and_validate(session=client, headers=AUTH, checks=checks)
