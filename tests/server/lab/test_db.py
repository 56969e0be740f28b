"""Database round trips, the schema version, and (when a server is reachable) PostgreSQL."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import pytest
from sqlalchemy import select, text
from sqlalchemy.exc import IntegrityError

from server.lab.db import (
    Checkpoint,
    CheckpointKind,
    Database,
    EpisodeRow,
    EpisodeStatus,
    Experiment,
    Job,
    JobKind,
    JobStatus,
    Lineage,
    NotFound,
    OperatorSession,
    Round,
    RoundStatus,
    SchemaMismatch,
    default_database_url,
    fetch,
)
from tests.postgres_server import postgres_url

__all__ = ["postgres_url"]  # the fixture, imported for pytest


def _round_trip(db: Database) -> None:
    db.create_all()
    with db.transaction() as session:
        experiment = Experiment(
            name="e1", task="lift", n_subtasks=2, config={"demo_dirs": ["/d"], "k": [1, 2.5]}
        )
        experiment.lineages.append(Lineage(mode="blendagger", training_target="blended"))
        experiment.lineages.append(Lineage(mode="hg_dagger", training_target="human"))
        session.add(experiment)
        base = Checkpoint(path="/ckpt/base", kind=CheckpointKind.BASE, metrics={"loss": 0.1})
        session.add(base)
        session.flush()
        tuned = Checkpoint(path="/ckpt/r0", kind=CheckpointKind.FINE_TUNED, parent_id=base.id)
        session.add(tuned)
        session.flush()
        round_ = Round(
            lineage=experiment.lineages[0],
            index=0,
            checkpoint_in_id=base.id,
            checkpoint_out_id=tuned.id,
            status=RoundStatus.TRAINED,
            evaluation={"success_rate": 0.5},
        )
        session.add(round_)
        session.flush()
        job = Job(
            kind=JobKind.FINE_TUNE,
            status=JobStatus.SUCCEEDED,
            progress=1.0,
            round_id=round_.id,
            result={"checkpoint_path": "/ckpt/r0"},
        )
        session.add(job)
        session.flush()
        round_.fine_tune_job_id = job.id
        operator = OperatorSession(
            id="s1",
            token_sha256="ab" * 32,
            label="P1",
            station="station-1",
            expires_at=datetime(2030, 1, 1, tzinfo=UTC),
        )
        session.add(operator)
        session.add(
            EpisodeRow(
                id="ep1",
                round_id=round_.id,
                path="/e/ep1.episode",
                source="collection",
                n_ticks=42,
                status=EpisodeStatus.COMPLETE,
                success=True,
                highest_subtask=2,
                operator_session_id="s1",
            )
        )
    with db.session() as session:
        experiment = session.scalars(select(Experiment)).one()
        assert experiment.config == {"demo_dirs": ["/d"], "k": [1, 2.5]}
        assert [(lin.mode, lin.training_target) for lin in experiment.lineages] == [
            ("blendagger", "blended"),
            ("hg_dagger", "human"),
        ]
        round_ = experiment.lineages[0].rounds[0]
        assert round_.status == RoundStatus.TRAINED and round_.evaluation == {"success_rate": 0.5}
        episode = round_.episodes[0]
        assert (episode.n_ticks, episode.status, episode.success, episode.highest_subtask) == (
            42,
            EpisodeStatus.COMPLETE,
            True,
            2,
        )
        assert episode.started_at.tzinfo is not None
        assert fetch(session, OperatorSession, "s1", "session").expires_at == datetime(2030, 1, 1, tzinfo=UTC)
        tuned = fetch(session, Checkpoint, round_.checkpoint_out_id, "checkpoint")
        assert tuned.kind == CheckpointKind.FINE_TUNED and tuned.parent_id is not None
        assert fetch(session, Job, round_.fine_tune_job_id, "job").result == {"checkpoint_path": "/ckpt/r0"}
        with pytest.raises(NotFound, match="no round with id 99"):
            fetch(session, Round, 99, "round")
    with pytest.raises(IntegrityError), db.transaction() as session:  # one lineage per method
        session.add(Lineage(experiment_id=1, mode="blendagger", training_target="blended"))
    with pytest.raises(IntegrityError), db.transaction() as session:  # enum columns are checked
        session.execute(text("UPDATE episodes SET status = 'lost' WHERE id = 'ep1'"))


def test_sqlite_round_trip(tmp_path: Path) -> None:
    db = Database(default_database_url(tmp_path))
    _round_trip(db)
    db.create_all()  # idempotent on an existing database
    db.dispose()


def test_schema_version_is_checked(tmp_path: Path) -> None:
    db = Database(default_database_url(tmp_path))
    db.create_all()
    with db.transaction() as session:
        session.execute(text("UPDATE schema_version SET version = 999"))
    with pytest.raises(SchemaMismatch, match="schema version 999"):
        Database(default_database_url(tmp_path)).create_all()


def test_naive_datetimes_and_memory_databases_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="in-memory"):
        Database("sqlite:///:memory:")
    db = Database(default_database_url(tmp_path))
    db.create_all()
    with pytest.raises(Exception, match="naive"), db.transaction() as session:
        session.add(
            OperatorSession(id="x", token_sha256="0" * 64, station="s", expires_at=datetime(2030, 1, 1))
        )


def test_postgresql_round_trip(postgres_url: str) -> None:
    """Against a real PostgreSQL server (tests/postgres_server.py starts one)."""
    db = Database(postgres_url)
    from server.lab.db import Base

    Base.metadata.drop_all(db.engine)
    try:
        _round_trip(db)
    finally:
        Base.metadata.drop_all(db.engine)
        db.dispose()


def test_rest_flow_on_postgresql(tmp_path: Path, postgres_url: str) -> None:
    """The experiments/rounds/episodes flow of the REST API with the index in PostgreSQL."""
    url = postgres_url
    from fastapi.testclient import TestClient

    from server.lab.context import LabConfig, LabContext
    from server.lab.db import Base
    from tests.server.lab.conftest import STAFF_TOKEN, collect, make_app, new_round, ok
    from tests.server.lab.standins import StandInStation

    probe = Database(url)
    try:
        Base.metadata.drop_all(probe.engine)
    finally:
        probe.dispose()
    lab = LabContext.open(LabConfig(var_dir=tmp_path / "var", db_url=url, staff_token=STAFF_TOKEN))
    try:
        app = make_app(lab, StandInStation(tmp_path / "episodes"))
        with TestClient(app, headers={"Authorization": f"Bearer {STAFF_TOKEN}"}) as client:
            setup = new_round(client)
            episodes = collect(client, setup["round"]["id"], 2)
            ok(
                client.put(
                    f"/api/episodes/{episodes[0]['id']}/label", json={"success": True, "highest_subtask": 2}
                )
            )
            ok(client.post(f"/api/episodes/{episodes[1]['id']}/discard"))
            listed = ok(client.get("/api/episodes", params={"success": True, "status": "complete"}))
            assert [e["id"] for e in listed] == [episodes[0]["id"]]
            assert client.get(f"/api/rounds/{setup['round']['id']}/export.hdf5").status_code == 200
            assert (
                client.post(
                    "/api/experiments", json={"name": "exp", "task": "lift", "methods": [{"mode": "teleop"}]}
                ).status_code
                == 409
            )
    finally:
        lab.close()
        cleanup = Database(url)
        Base.metadata.drop_all(cleanup.engine)
        cleanup.dispose()
