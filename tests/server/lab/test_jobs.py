"""The job runner (threads and subprocesses), and fine-tune / evaluation jobs over REST."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from server.lab.context import LabContext
from server.lab.db import Database, Job, JobKind, JobStatus, default_database_url, fetch
from server.lab.jobs import JobContext, JobFailed, JobRunner, run_in_subprocess
from server.lab.worker_loader import WorkerCheckpointLoader
from tests.fuzz.scripted_worker import LoadOnlyWorker
from tests.server.lab.conftest import TARGETS, collect, new_round, ok
from tests.server.lab.standins import write_synthetic_episode


@pytest.fixture
def runner(tmp_path: Path) -> Iterator[tuple[Database, JobRunner]]:
    db = Database(default_database_url(tmp_path))
    db.create_all()
    jobs = JobRunner(db, tmp_path / "jobs")
    yield db, jobs
    jobs.shutdown()


def _job(db: Database, job_id: int) -> Job:
    with db.session() as session:
        return fetch(session, Job, job_id, "job")


def test_thread_job_reports_progress_and_result(runner: tuple[Database, JobRunner]) -> None:
    db, jobs = runner
    seen: list[float] = []

    def work(context: JobContext) -> dict[str, Any]:
        for i in range(1, 4):
            context.report(i / 4, f"step {i}")
            seen.append(_job(db, context.job_id).progress)
        context.report(float("nan"))  # ignored
        return {"answer": 42}

    job_id = jobs.submit(JobKind.EVALUATION, work, params={"n": 3})
    assert jobs.wait(job_id, timeout_s=30) == JobStatus.SUCCEEDED
    job = _job(db, job_id)
    assert seen == [0.25, 0.5, 0.75] and job.progress == 1.0 and job.result == {"answer": 42}
    assert job.message == "step 3" and job.started_at is not None and job.ended_at is not None
    assert "step 2" in Path(job.log_path).read_text()


def test_failing_jobs_report_the_failure(runner: tuple[Database, JobRunner]) -> None:
    db, jobs = runner
    failures: list[str] = []

    def broken(_context: JobContext) -> dict[str, Any]:
        raise ZeroDivisionError("division by zero in the loss")

    def clear(_context: JobContext) -> dict[str, Any]:
        raise JobFailed("no episodes to train on; collect some first")

    first = jobs.submit(JobKind.FINE_TUNE, broken, on_failure=lambda _s, _j, m: failures.append(m))
    second = jobs.submit(JobKind.FINE_TUNE, clear)
    assert jobs.wait(first, 30) == JobStatus.FAILED and jobs.wait(second, 30) == JobStatus.FAILED
    assert _job(db, first).message == "ZeroDivisionError: division by zero in the loss" == failures[0]
    assert _job(db, second).message == "no episodes to train on; collect some first"
    assert "Traceback" in Path(_job(db, first).log_path).read_text()

    def bad_hook(_session: Any, _job: Job, _result: dict[str, Any]) -> None:
        raise KeyError("checkpoint_path")

    third = jobs.submit(JobKind.FINE_TUNE, lambda _c: {}, on_success=bad_hook)
    assert jobs.wait(third, 30) == JobStatus.FAILED
    assert _job(db, third).message.startswith("recording the result failed: KeyError")


def test_subprocess_jobs(runner: tuple[Database, JobRunner], tmp_path: Path) -> None:
    db, jobs = runner
    paths = [str(write_synthetic_episode(tmp_path / f"e{i}.episode", 10 + i, i)) for i in range(3)]

    def counting(context: JobContext) -> dict[str, Any]:
        return run_in_subprocess(context, f"{TARGETS}:count_ticks", {"paths": paths}, timeout_s=120)

    def failing(context: JobContext) -> dict[str, Any]:
        return run_in_subprocess(context, f"{TARGETS}:fail_with_message", {}, timeout_s=120)

    def dying(context: JobContext) -> dict[str, Any]:
        return run_in_subprocess(context, f"{TARGETS}:die_hard", {}, timeout_s=120)

    ids = [jobs.submit(JobKind.EVALUATION, f) for f in (counting, failing, dying)]
    statuses = [jobs.wait(i, 120) for i in ids]
    assert statuses == [JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.FAILED]
    counted, failed, died = (_job(db, i) for i in ids)
    assert counted.result == {"ticks": {"e0": 10, "e1": 11, "e2": 12}}
    assert "counted 33 ticks" in Path(counted.log_path).read_text()  # the child's stdout is logged
    assert failed.message == "the training data has no intervention ticks; collect corrections first"
    assert failed.progress == 0.25
    assert died.message == "the job process exited with code 3 without a result"


def test_subprocess_runs_niced_with_capped_thread_pools(runner: tuple[Database, JobRunner]) -> None:
    db, jobs = runner
    parent_niceness = os.nice(0)

    def probe(context: JobContext) -> dict[str, Any]:
        return run_in_subprocess(context, f"{TARGETS}:report_environment", {}, niceness=5, cpu_threads=1)

    job_id = jobs.submit(JobKind.EVALUATION, probe)
    assert jobs.wait(job_id, 120) == JobStatus.SUCCEEDED
    result = _job(db, job_id).result
    assert result is not None
    assert result["niceness"] == min(parent_niceness + 5, 19) and result["omp"] == result["openblas"] == "1"
    assert result["numpy_before_target"] is False  # so the caps applied when numpy started
    assert result["idle"] is False

    def idle_probe(context: JobContext) -> dict[str, Any]:
        return run_in_subprocess(context, f"{TARGETS}:report_environment", {}, idle_priority=True)

    job_id = jobs.submit(JobKind.EVALUATION, idle_probe)
    assert jobs.wait(job_id, 300) == JobStatus.SUCCEEDED
    result = _job(db, job_id).result
    assert result is not None and result["idle"] is hasattr(os, "SCHED_IDLE")


def test_unknown_targets_fail_clearly(runner: tuple[Database, JobRunner]) -> None:
    db, jobs = runner

    def missing(context: JobContext) -> dict[str, Any]:
        return run_in_subprocess(context, f"{TARGETS}:no_such_function", {})

    job_id = jobs.submit(JobKind.EVALUATION, missing)
    assert jobs.wait(job_id, 120) == JobStatus.FAILED
    assert "cannot import job function" in _job(db, job_id).message


def test_recover_marks_stale_jobs_failed(tmp_path: Path) -> None:
    db = Database(default_database_url(tmp_path))
    db.create_all()
    with db.transaction() as session:
        session.add(Job(kind=JobKind.FINE_TUNE, status=JobStatus.RUNNING))
        session.add(Job(kind=JobKind.EVALUATION, status=JobStatus.SUCCEEDED))
    jobs = JobRunner(db, tmp_path / "jobs")
    assert jobs.recover() == [1]
    assert _job(db, 1).status == JobStatus.FAILED and "start it again" in _job(db, 1).message
    assert _job(db, 2).status == JobStatus.SUCCEEDED
    jobs.shutdown()


def _poll(client: TestClient, job_id: int, timeout_s: float = 120.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = ok(client.get(f"/api/jobs/{job_id}"))
        assert 0.0 <= job["progress"] <= 1.0
        if job["status"] in ("succeeded", "failed"):
            return job  # type: ignore[no-any-return]
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} did not finish")


def test_fine_tune_round_over_rest(client: TestClient, lab: LabContext) -> None:
    setup = new_round(client, config={"demo_dirs": []})
    round_id, lineage_id = setup["round"]["id"], setup["lineage"]["id"]
    early = client.post(f"/api/rounds/{round_id}/fine-tune", json={})
    assert early.status_code == 409 and "collect" in early.text
    episodes = collect(client, round_id, 3)
    ok(client.post(f"/api/episodes/{episodes[0]['id']}/discard"))
    running = ok(client.post(f"/api/rounds/{round_id}/episodes", json={}), 201)
    assert client.post(f"/api/rounds/{round_id}/fine-tune", json={}).status_code == 409  # stop it first
    ok(client.post(f"/api/episodes/{running['id']}/stop"))
    assert client.post(f"/api/rounds/{round_id}/fine-tune", json={"num_steps": 0}).status_code == 422

    job = ok(client.post(f"/api/rounds/{round_id}/fine-tune", json={"num_steps": 5}), 202)
    assert job["kind"] == "fine_tune" and job["round_id"] == round_id
    assert client.post(f"/api/rounds/{round_id}/fine-tune", json={}).status_code == 409  # already training
    done = _poll(client, job["id"])
    assert done["status"] == "succeeded", done["message"]
    assert done["result"]["hot_loaded"] == "not configured"
    detail = ok(client.get(f"/api/rounds/{round_id}"))
    assert detail["status"] == "trained" and detail["fine_tune_job"]["id"] == job["id"]
    out = detail["checkpoint_out"]
    assert out["kind"] == "fine_tuned" and out["parent_id"] == setup["checkpoint"]["id"]
    trained_on = (Path(out["path"]) / "episodes.txt").read_text().split()
    expected = sorted(f"{e['id']}.episode" for e in [*episodes[1:], running])  # the discarded one is left out
    assert trained_on == expected and out["metrics"]["n_files"] == 3

    # round 1 starts from round 0's checkpoint out, and aggregates both rounds' data
    round1 = ok(client.post(f"/api/lineages/{lineage_id}/rounds", json={}), 201)
    assert round1["index"] == 1 and round1["checkpoint_in_id"] == out["id"]
    collect(client, round1["id"], 1, seed0=10)
    job1 = ok(client.post(f"/api/rounds/{round1['id']}/fine-tune", json={"num_steps": 5}), 202)
    done1 = _poll(client, job1["id"])
    assert done1["status"] == "succeeded" and done1["result"]["metrics"]["n_files"] == 4
    assert len(done1["params"]["episode_ids"]) == 4
    assert "half way" in client.get(f"/api/jobs/{job1['id']}/log").text


def test_failed_fine_tune_marks_round_failed_and_can_be_retried(
    client: TestClient, lab: LabContext, lab_config: Any
) -> None:
    from dataclasses import replace

    setup = new_round(client)
    round_id = setup["round"]["id"]
    collect(client, round_id, 1)
    lab.config = replace(lab_config, fine_tune_target="tests.server.lab.job_targets:fail_with_message")
    job = ok(client.post(f"/api/rounds/{round_id}/fine-tune", json={}), 202)
    failed = _poll(client, job["id"])
    assert failed["status"] == "failed" and "no intervention ticks" in failed["message"]
    assert ok(client.get(f"/api/rounds/{round_id}"))["status"] == "failed"
    assert [j["id"] for j in ok(client.get("/api/jobs", params={"status": "failed"}))] == [job["id"]]
    lab.config = lab_config
    more = ok(client.post(f"/api/rounds/{round_id}/episodes", json={}), 201)  # a failed round still collects
    assert client.post(f"/api/rounds/{round_id}/fine-tune", json={}).status_code == 409  # stop it first
    ok(client.post(f"/api/episodes/{more['id']}/stop"))
    retry = ok(client.post(f"/api/rounds/{round_id}/fine-tune", json={"hot_load": False}), 202)
    done = _poll(client, retry["id"])
    assert done["status"] == "succeeded" and done["result"]["hot_loaded"] is None
    assert done["result"]["metrics"]["n_files"] == 2
    assert ok(client.get(f"/api/rounds/{round_id}"))["status"] == "trained"


def test_evaluation_jobs(client: TestClient) -> None:
    setup = new_round(client)
    checkpoint_id, round_id = setup["checkpoint"]["id"], setup["round"]["id"]
    assert client.post(f"/api/rounds/{round_id}/evaluate", json={}).status_code == 409  # not trained yet
    assert client.post(f"/api/checkpoints/{checkpoint_id}/evaluate", json={}).status_code == 422  # no task
    assert (
        client.post(f"/api/checkpoints/{checkpoint_id}/evaluate", json={"n_rollouts": 0}).status_code == 422
    )
    job = ok(
        client.post(
            f"/api/checkpoints/{checkpoint_id}/evaluate",
            json={"n_rollouts": 3, "seed": 5, "max_ticks": 200, "round_id": round_id},
        ),
        202,
    )
    done = _poll(client, job["id"])
    assert done["status"] == "succeeded", done["message"]
    result = done["result"]
    assert (
        result["n_rollouts"] == 3 and result["success_rate"] == 1.0 and result["subtask_rates"] == [1.0, 1.0]
    )
    assert [r["seed"] for r in result["rollouts"]] == [5, 6, 7]
    assert ok(client.get(f"/api/rounds/{round_id}"))["evaluation"] == result
    assert ok(client.get(f"/api/checkpoints/{checkpoint_id}"))["metrics"]["evaluation"] == result
    # each rollout was recorded and indexed as an evaluation episode of the round
    indexed = ok(client.get("/api/episodes", params={"source": "evaluation", "round_id": round_id}))
    assert [e["seed"] for e in indexed] == [5, 6, 7] and all(e["has_file"] and e["success"] for e in indexed)
    assert [e["id"] for e in indexed] == [f"job{job['id']}-{i:03d}-seed{5 + i}" for i in range(3)]
    download = client.get(f"/api/episodes/{indexed[0]['id']}/file")
    assert download.status_code == 200 and len(download.content) > 0
    # evaluation episodes are never training data
    assert client.post(f"/api/rounds/{round_id}/fine-tune", json={}).status_code == 409
    assert client.get(f"/api/rounds/{round_id}/export.hdf5").status_code == 409
    assert (
        client.get(f"/api/rounds/{round_id}/export.hdf5", params={"include_evaluation": True}).status_code
        == 200
    )


def test_worker_checkpoint_loader() -> None:
    with LoadOnlyWorker(detail="ckpt-new") as worker:
        assert WorkerCheckpointLoader(f"ws://127.0.0.1:{worker.port}").load("/ckpt/r1") == "ckpt-new"
        assert worker.loaded == ["/ckpt/r1"]
    with LoadOnlyWorker(refuse=True) as worker, pytest.raises(Exception, match="no checkpoint there"):
        WorkerCheckpointLoader(f"ws://127.0.0.1:{worker.port}", timeout_s=5).load("/missing")


def test_fine_tune_hot_loads_into_the_worker(client: TestClient, lab: LabContext) -> None:
    with LoadOnlyWorker(detail="ckpt-new") as worker:
        lab.checkpoint_loader = WorkerCheckpointLoader(f"ws://127.0.0.1:{worker.port}", timeout_s=10)
        round_id = new_round(client)["round"]["id"]
        collect(client, round_id, 1)
        job = ok(client.post(f"/api/rounds/{round_id}/fine-tune", json={}), 202)
        done = _poll(client, job["id"])
        assert done["status"] == "succeeded" and done["result"]["hot_loaded"] == "loaded: ckpt-new"
        assert worker.loaded == [done["result"]["checkpoint_path"]]


def test_job_in_a_rolled_back_transaction_never_runs(runner: tuple[Database, JobRunner]) -> None:
    db, jobs = runner
    ran = threading.Event()

    def work(_context: JobContext) -> dict[str, Any]:
        ran.set()
        return {}

    with db.session() as session:
        jobs.submit(JobKind.EVALUATION, work, session=session)
        session.rollback()
    with db.session() as session:
        committed_id = jobs.submit(JobKind.EVALUATION, lambda _c: {"ok": True}, session=session)
        session.commit()
    assert jobs.wait(committed_id, 30) == JobStatus.SUCCEEDED
    assert not ran.is_set()  # the rolled-back job's function never ran
    with db.session() as session:
        ids = session.scalars(select(Job.id)).all()
    assert ids == [committed_id]  # the rolled-back row was never persisted


def test_restart_fails_the_interrupted_fine_tune_and_its_round(client: TestClient, lab: LabContext) -> None:
    from server.lab.db import Round, RoundStatus

    round_id = new_round(client)["round"]["id"]
    with lab.db.transaction() as session:
        job = Job(kind=JobKind.FINE_TUNE, status=JobStatus.RUNNING, round_id=round_id)
        session.add(job)
        session.flush()
        round_ = fetch(session, Round, round_id, "round")
        round_.status, round_.fine_tune_job_id = RoundStatus.FINE_TUNING, job.id
    reopened = LabContext.open(lab.config)  # as after a crash of the server
    try:
        with reopened.db.session() as session:
            assert fetch(session, Round, round_id, "round").status == RoundStatus.FAILED
            assert fetch(session, Job, job.id, "job").status == JobStatus.FAILED
    finally:
        reopened.close()
    collect(client, round_id, 1)
    retry = ok(client.post(f"/api/rounds/{round_id}/fine-tune", json={}), 202)
    assert _poll(client, retry["id"])["status"] == "succeeded"


def test_job_priority_from_the_environment(lab_config: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    from server.lab.context import JOB_PRIORITY_ENV
    from server.lab.db import LabError

    monkeypatch.setenv(JOB_PRIORITY_ENV, "idle")
    context = LabContext.open(lab_config)
    assert context.config.job_idle_priority is True
    context.close()
    monkeypatch.setenv(JOB_PRIORITY_ENV, "realtime")
    with pytest.raises(LabError, match="valid: idle, nice"):
        LabContext.open(lab_config)


def test_hot_load_waits_for_the_running_episode_and_manual_load(
    client: TestClient, lab: LabContext, lab_config: Any
) -> None:
    from dataclasses import replace

    round_id = new_round(client)["round"]["id"]
    checkpoint_id = ok(client.get(f"/api/rounds/{round_id}"))["checkpoint_in_id"]
    assert client.post(f"/api/checkpoints/{checkpoint_id}/load").status_code == 503  # no worker
    collect(client, round_id, 1)
    with LoadOnlyWorker(detail="ckpt-new") as worker:
        lab.checkpoint_loader = WorkerCheckpointLoader(f"ws://127.0.0.1:{worker.port}", timeout_s=10)
        lab.config = replace(lab_config, hot_load_wait_s=0.5)
        # an episode of another lineage runs through the whole fine-tune: the load is deferred
        lineage2 = ok(client.get("/api/experiments"))[0]["lineages"][1]["id"]
        round2 = ok(
            client.post(f"/api/lineages/{lineage2}/rounds", json={"checkpoint_in_id": checkpoint_id}), 201
        )
        running = ok(client.post(f"/api/rounds/{round2['id']}/episodes", json={}), 201)
        job = ok(client.post(f"/api/rounds/{round_id}/fine-tune", json={}), 202)
        done = _poll(client, job["id"])
        assert (
            done["status"] == "succeeded"
            and done["result"]["hot_loaded"] == "deferred: an episode is running"
        )
        assert worker.loaded == [] and "still running" in client.get(f"/api/jobs/{job['id']}/log").text
        out_id = ok(client.get(f"/api/rounds/{round_id}"))["checkpoint_out_id"]
        assert client.post(f"/api/checkpoints/{out_id}/load").status_code == 409
        ok(client.post(f"/api/episodes/{running['id']}/stop"))
        loaded = ok(client.post(f"/api/checkpoints/{out_id}/load"))
        assert loaded["worker_detail"] == "ckpt-new" and worker.loaded == [loaded["checkpoint"]["path"]]
    assert client.post("/api/checkpoints/999/load").status_code == 404
    lab.checkpoint_loader = WorkerCheckpointLoader("ws://127.0.0.1:9", timeout_s=2)  # nobody listens
    refused = client.post(f"/api/checkpoints/{out_id}/load")
    assert refused.status_code == 502 and "did not load" in refused.text
