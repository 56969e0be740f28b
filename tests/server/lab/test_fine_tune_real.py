"""The real job bodies: ``policy_worker``'s IWR fine-tuning on tiny synthetic episodes, then an
autonomous evaluation of the new checkpoint on the MuJoCo adapter, both started over REST."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_episode
from server.lab.context import DEFAULT_EVALUATE_TARGET, DEFAULT_FINE_TUNE_TARGET, LabContext
from tests.server.lab.conftest import STAFF_TOKEN, collect, make_app, new_round, ok
from tests.server.lab.standins import StandInStation, write_synthetic_episode

pytest.importorskip("torch")
pytest.importorskip("robosuite")

# The MuJoCo adapter's low-dimensional observations on "lift" (robot_adapters.mujoco_sim.LOW_DIM_KEYS)
LIFT_SHAPES: dict[str, tuple[int, ...]] = {
    "robot0_eef_pos": (3,),
    "robot0_eef_quat": (4,),
    "robot0_gripper_qpos": (2,),
    "robot0_joint_pos": (7,),
    "object-state": (10,),
}


def _poll(client: TestClient, job_id: int, timeout_s: float = 150.0) -> tuple[dict[str, Any], list[float]]:
    progress = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        state = ok(client.get(f"/api/jobs/{job_id}"))
        progress.append(state["progress"])
        if state["status"] in ("succeeded", "failed"):
            return state, progress
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} did not finish")


@pytest.fixture
def lift_client(lab: LabContext, tmp_path: Path) -> Iterator[TestClient]:
    lab.config = replace(
        lab.config, fine_tune_target=DEFAULT_FINE_TUNE_TARGET, evaluate_target=DEFAULT_EVALUATE_TARGET
    )
    station = StandInStation(tmp_path / "episodes", shapes=LIFT_SHAPES)
    with TestClient(make_app(lab, station), headers={"Authorization": f"Bearer {STAFF_TOKEN}"}) as client:
        yield client


def _fine_tune(client: TestClient, tmp_path: Path) -> dict[str, Any]:
    """Train a tiny base checkpoint, collect two episodes and fine-tune the round over REST."""
    from policy_worker.checkpoint import load_checkpoint
    from policy_worker.training import base_config, train_policy

    demos = tmp_path / "demos"
    for i in range(2):
        write_synthetic_episode(
            demos / f"demo-{i}.episode", 40, seed=i, source=EpisodeSource.DEMO, shapes=LIFT_SHAPES
        )
    base = train_policy(
        base_config(
            "cpu-small",
            (demos,),
            tmp_path / "base",
            num_steps=2,
            batch_size=8,
            warmup_steps=1,
            progress=False,
            torch_threads=1,
        )
    )
    setup = new_round(client, config={"demo_dirs": [str(demos)]})
    checkpoint = ok(client.post("/api/checkpoints", json={"path": str(base)}), 201)
    lineage_id = setup["experiment"]["lineages"][1]["id"]
    round_ = ok(
        client.post(f"/api/lineages/{lineage_id}/rounds", json={"checkpoint_in_id": checkpoint["id"]}), 201
    )
    collect(client, round_["id"], 2)

    job = ok(client.post(f"/api/rounds/{round_['id']}/fine-tune", json={"num_steps": 3}), 202)
    state, progress = _poll(client, job["id"])
    log = client.get(f"/api/jobs/{job['id']}/log").text
    assert state["status"] == "succeeded", (state["message"], log)
    assert progress == sorted(progress) and progress[-1] == 1.0 and "training step 3/3" in log
    metrics = state["result"]["metrics"]
    assert metrics["steps"] == 3 and metrics["d_i"] > 0 and metrics["d_r"] > 0  # IWR pools from both sources
    detail = ok(client.get(f"/api/rounds/{round_['id']}"))
    assert detail["status"] == "trained" and detail["checkpoint_out"]["parent_id"] == checkpoint["id"]
    assert load_checkpoint(Path(detail["checkpoint_out"]["path"])) is not None
    return round_  # type: ignore[no-any-return]


def test_fine_tune_job_with_the_real_trainer(lift_client: TestClient, tmp_path: Path) -> None:
    _fine_tune(lift_client, tmp_path)


@pytest.mark.slow  # 1-2 min on a shared CPU; part of the suite (deselect with -m "not slow")
def test_evaluation_job_in_mujoco_after_fine_tuning(lift_client: TestClient, tmp_path: Path) -> None:
    client = lift_client
    round_ = _fine_tune(client, tmp_path)
    evaluation = ok(
        client.post(
            f"/api/rounds/{round_['id']}/evaluate", json={"n_rollouts": 2, "seed": 11, "max_ticks": 15}
        ),
        202,
    )
    state, _ = _poll(client, evaluation["id"])
    assert state["status"] == "succeeded", (
        state["message"],
        client.get(f"/api/jobs/{evaluation['id']}/log").text,
    )
    result = state["result"]
    assert result["n_rollouts"] == 2 and [r["seed"] for r in result["rollouts"]] == [11, 12]
    assert 0.0 <= result["success_rate"] <= 1.0 and len(result["subtask_rates"]) == result["n_subtasks"]
    assert all(1 <= r["n_ticks"] <= 15 for r in result["rollouts"])
    assert ok(client.get(f"/api/rounds/{round_['id']}"))["evaluation"] == result
    recorded = ok(client.get("/api/episodes", params={"source": "evaluation", "round_id": round_["id"]}))
    assert [e["n_ticks"] for e in recorded] == [r["n_ticks"] for r in result["rollouts"]]
    for rollout in result["rollouts"]:
        episode = read_episode(Path(rollout["episode_path"]))
        assert episode.header.source == EpisodeSource.EVALUATION and episode.header.task == "lift"
        assert episode.n_ticks == rollout["n_ticks"] and set(episode.observation) == set(LIFT_SHAPES)
