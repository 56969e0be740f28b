"""Checkpoint paths are confined to the checkpoint roots, and jobs get them resolved (issue 13, item 10).

The lab app with the job functions of ``tests.server.lab.job_targets`` (real subprocess jobs, no
torch) and a stand-in station that records real episode files. A checkpoint row whose path lies
outside the roots (written before this check existed, or by another tool) is refused at use:
evaluation, fine-tuning and hot-loading answer 400 and start nothing.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.lab.checkpoint_roots import CheckpointPathRefused, confine_checkpoint_path
from server.lab.context import LabConfig, LabContext
from server.lab.db import Checkpoint, CheckpointKind, Round, RoundStatus
from server.lab.worker_loader import WorkerCheckpointLoader
from tests.server.lab.conftest import STAFF_TOKEN, TARGETS, collect, make_app, ok
from tests.server.lab.standins import StandInStation


@pytest.fixture
def lab(tmp_path: Path) -> Iterator[LabContext]:
    config = LabConfig(
        var_dir=tmp_path / "var",
        staff_token=STAFF_TOKEN,
        fine_tune_target=f"{TARGETS}:fake_fine_tune",
        evaluate_target=f"{TARGETS}:fake_evaluate",
        job_idle_priority=False,
    )
    context = LabContext.open(config)
    yield context
    context.close()


@pytest.fixture
def client(lab: LabContext, tmp_path: Path) -> Iterator[TestClient]:
    app = make_app(lab, StandInStation(tmp_path / "episodes"))
    with TestClient(app, headers={"Authorization": f"Bearer {STAFF_TOKEN}"}) as test_client:
        yield test_client


def _root(lab: LabContext) -> Path:
    return (lab.config.var_dir / "checkpoints").resolve()


def _wait(client: TestClient, job_id: int, timeout_s: float = 120.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = ok(client.get(f"/api/jobs/{job_id}"))
        if job["status"] in ("succeeded", "failed"):
            return job  # type: ignore[no-any-return]
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not finish in {timeout_s} s")


def _round_with_episode(client: TestClient, checkpoint_id: int) -> dict[str, Any]:
    experiment = ok(
        client.post("/api/experiments", json={"name": "e", "task": "lift", "methods": [{"mode": "teleop"}]}),
        201,
    )
    lineage_id = experiment["lineages"][0]["id"]
    round_ = ok(
        client.post(f"/api/lineages/{lineage_id}/rounds", json={"checkpoint_in_id": checkpoint_id}), 201
    )
    collect(client, round_["id"], 1)
    return round_  # type: ignore[no-any-return]


def _legacy_checkpoint(lab: LabContext, path: str) -> int:
    """A row written without the API's check (an older server, another tool)."""
    with lab.db.transaction() as session:
        row = Checkpoint(path=path, kind=CheckpointKind.BASE, metrics={})
        session.add(row)
        session.flush()
        return row.id


def test_evaluation_gets_the_resolved_absolute_path(client: TestClient, lab: LabContext) -> None:
    checkpoint = ok(client.post("/api/checkpoints", json={"path": "nested/../base"}), 201)
    assert checkpoint["path"] == str(_root(lab) / "base")
    job = ok(
        client.post(f"/api/checkpoints/{checkpoint['id']}/evaluate", json={"task": "lift", "n_rollouts": 1}),
        202,
    )
    assert job["params"]["checkpoint_path"] == str(_root(lab) / "base")


def test_a_relative_stored_path_resolves_against_the_first_root_not_the_cwd(
    client: TestClient, lab: LabContext
) -> None:
    checkpoint_id = _legacy_checkpoint(lab, "legacy/ckpt")
    job = ok(
        client.post(f"/api/checkpoints/{checkpoint_id}/evaluate", json={"task": "lift", "n_rollouts": 1}), 202
    )
    assert job["params"]["checkpoint_path"] == str(_root(lab) / "legacy" / "ckpt")


def test_stored_paths_outside_the_roots_are_refused_at_use(client: TestClient, lab: LabContext) -> None:
    outside = _legacy_checkpoint(lab, "../../../../etc/passwd")
    evaluate = client.post(f"/api/checkpoints/{outside}/evaluate", json={"task": "lift", "n_rollouts": 1})
    assert evaluate.status_code == 400 and "/etc/passwd" in evaluate.json()["detail"], evaluate.text
    lab.checkpoint_loader = WorkerCheckpointLoader("ws://127.0.0.1:9", timeout_s=1)  # nobody listens
    load = client.post(f"/api/checkpoints/{outside}/load")
    assert load.status_code == 400 and "outside the checkpoint roots" in load.json()["detail"], load.text
    round_ = _round_with_episode(client, outside)
    fine_tune = client.post(f"/api/rounds/{round_['id']}/fine-tune", json={})
    assert fine_tune.status_code == 400 and "outside" in fine_tune.json()["detail"], fine_tune.text
    assert ok(client.get("/api/jobs")) == []  # nothing was started
    with lab.db.session() as session:
        row = session.get(Round, round_["id"])
        assert row is not None and row.status == RoundStatus.COLLECTING


def test_fine_tune_gets_absolute_paths_and_writes_under_the_first_root(
    client: TestClient, lab: LabContext
) -> None:
    base = ok(client.post("/api/checkpoints", json={"path": "base"}), 201)
    round_ = _round_with_episode(client, base["id"])
    job = ok(client.post(f"/api/rounds/{round_['id']}/fine-tune", json={"hot_load": False}), 202)
    assert job["params"]["checkpoint_in"] == str(_root(lab) / "base")
    done = _wait(client, job["id"])
    assert done["status"] == "succeeded", done["message"]
    out = Path(ok(client.get(f"/api/rounds/{round_['id']}"))["checkpoint_out"]["path"])
    assert out.is_absolute() and out.parent == _root(lab) and (out / "episodes.txt").is_file()
    evaluate = ok(client.post(f"/api/rounds/{round_['id']}/evaluate", json={"n_rollouts": 1}), 202)
    assert evaluate["params"]["checkpoint_path"] == str(out)


def test_confinement_resolves_symlinks_and_names_the_roots(tmp_path: Path) -> None:
    root, other = tmp_path / "root", tmp_path / "other"
    (root / "inner").mkdir(parents=True)
    other.mkdir()
    (root / "in-link").symlink_to(root / "inner")
    (root / "out-link").symlink_to(other)
    (root / "loop").symlink_to(root / "loop")
    assert confine_checkpoint_path("in-link/ckpt", [root]) == (root / "inner" / "ckpt").resolve()
    assert confine_checkpoint_path(str(other / "c"), [root, other]) == (other / "c").resolve()
    for bad in ("out-link/ckpt", str(other), "..", "/etc/passwd", "", "a\x00b"):
        with pytest.raises(CheckpointPathRefused) as info:
            confine_checkpoint_path(bad, [root])
        assert "checkpoint path" in str(info.value)
    with pytest.raises(CheckpointPathRefused, match=r"resolve|outside"):
        confine_checkpoint_path("loop/ckpt", [root])


def test_lab_config_roots(tmp_path: Path) -> None:
    default = LabConfig(var_dir=tmp_path / "var")
    assert default.checkpoint_root_dirs == (
        (tmp_path / "var" / "checkpoints").resolve(),
        (tmp_path / "var" / "experiments").resolve(),
    )
    custom = LabConfig(var_dir=tmp_path / "var", checkpoint_roots=(tmp_path / "models",))
    assert custom.checkpoint_root_dirs == ((tmp_path / "models").resolve(),)
    with pytest.raises(ValueError, match="checkpoint_roots"):
        LabConfig(checkpoint_roots=("var/checkpoints",))  # type: ignore[arg-type]
