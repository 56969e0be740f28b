"""A real fine-tune run as a lab job: ``GET /api/jobs/{id}`` shows training progress (step, loss)
while it runs, reported by the trainer's callback, and the checkpoint keeps its losses per step."""

from __future__ import annotations

import math
import re
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import pytest
from fastapi.testclient import TestClient

from policy_worker.progress import TrainingProgress
from server.core.episode_format import EpisodeSource
from server.core.loss_log import LOSS_LOG_NAME, read_loss_log
from server.lab.context import DEFAULT_FINE_TUNE_TARGET, LabContext
from server.lab.round_jobs import TrainingReporter
from tests.server.lab.conftest import STAFF_TOKEN, collect, make_app, new_round, ok
from tests.server.lab.standins import StandInStation, write_synthetic_episode
from tests.server.lab.test_fine_tune_real import LIFT_SHAPES

pytest.importorskip("torch")

STEPS = 20  # cpu-small on 160 samples, batch 64: a few seconds on one shared core
TRAINING_MESSAGE = re.compile(rf"training step (\d+)/{STEPS}: loss (\S+), (\S+) samples/s")


class Sample(NamedTuple):
    status: str
    progress: float
    message: str


@pytest.fixture
def client(lab: LabContext, tmp_path: Path) -> Iterator[TestClient]:
    lab.config = replace(lab.config, fine_tune_target=DEFAULT_FINE_TUNE_TARGET)
    station = StandInStation(tmp_path / "episodes", shapes=LIFT_SHAPES)
    with TestClient(
        make_app(lab, station), headers={"Authorization": f"Bearer {STAFF_TOKEN}"}
    ) as test_client:
        yield test_client


def _base_checkpoint(tmp_path: Path) -> tuple[Path, Path]:
    from policy_worker.training import base_config, train_policy

    demos = tmp_path / "demos"
    for i in range(2):
        write_synthetic_episode(
            demos / f"demo-{i}.episode", 40, seed=i, source=EpisodeSource.DEMO, shapes=LIFT_SHAPES
        )
    config = base_config(
        "cpu-small", (demos,), tmp_path / "base", num_steps=2, batch_size=8, warmup_steps=1, progress=False
    )
    return demos, train_policy(config)


def _poll(client: TestClient, job_id: int, timeout_s: float = 180.0) -> list[Sample]:
    samples = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        state = ok(client.get(f"/api/jobs/{job_id}"))
        samples.append(Sample(state["status"], state["progress"], state["message"]))
        if state["status"] in ("succeeded", "failed"):
            return samples
        time.sleep(0.02)
    raise AssertionError(f"job {job_id} did not finish in {timeout_s} s")


def test_job_progress_moves_with_each_training_step(client: TestClient, tmp_path: Path) -> None:
    demos, base = _base_checkpoint(tmp_path)
    setup = new_round(client, config={"demo_dirs": [str(demos)]})
    checkpoint = ok(client.post("/api/checkpoints", json={"path": str(base)}), 201)
    lineage_id = setup["experiment"]["lineages"][1]["id"]
    round_ = ok(
        client.post(f"/api/lineages/{lineage_id}/rounds", json={"checkpoint_in_id": checkpoint["id"]}), 201
    )
    collect(client, round_["id"], 2)
    job = ok(
        client.post(f"/api/rounds/{round_['id']}/fine-tune", json={"num_steps": STEPS, "hot_load": False}),
        202,
    )
    samples = _poll(client, job["id"])
    log = client.get(f"/api/jobs/{job['id']}/log").text
    assert samples[-1].status == "succeeded", (samples[-1].message, log)

    training = [
        (s.progress, TRAINING_MESSAGE.fullmatch(s.message))
        for s in samples
        if s.status == "running" and s.message.startswith("training step")
    ]
    assert all(match is not None for _, match in training), training
    seen = sorted({(p, int(m.group(1)), float(m.group(2))) for p, m in training if m is not None})
    # progress rose at least twice while training ran, the step with it, and every loss is finite
    assert len(seen) >= 3, seen
    assert [step for _, step, _ in seen] == sorted({step for _, step, _ in seen}), seen
    assert all(math.isfinite(loss) for _, _, loss in seen), seen
    assert 0.0 < seen[0][0] < seen[-1][0] < 1.0
    assert "\r" not in log  # no console progress bar was drawn into the job's log

    out = Path(ok(client.get(f"/api/rounds/{round_['id']}"))["checkpoint_out"]["path"])
    losses = read_loss_log(out / LOSS_LOG_NAME)
    assert list(losses.step) == list(range(1, STEPS + 1))
    reported = {step: loss for _, step, loss in seen}
    for step, loss in reported.items():  # the job reported the trainer's own numbers
        assert loss == pytest.approx(losses.loss[step - 1], rel=1e-3)


def test_the_job_reporter_reports_about_every_percent_and_always_the_last_step() -> None:
    reports: list[tuple[float, str]] = []
    reporter = TrainingReporter(lambda progress, message="": reports.append((progress, message)))
    for step in range(1, 1001):
        reporter(TrainingProgress(step, 1000, 0.5, 1e-4, 640.0, step * 0.01))
    fractions = [p for p, _ in reports]
    assert 90 <= len(reports) <= 95  # a database write per 1 % of the 0.02..0.95 span, not per step
    assert fractions == sorted(fractions) and fractions[0] == pytest.approx(0.02093)
    assert reports[-1] == (pytest.approx(0.95), "training step 1000/1000: loss 0.5, 640 samples/s")
    with pytest.raises(ValueError):
        TrainingReporter(lambda progress, message="": None, start=0.5, span=0.6)
