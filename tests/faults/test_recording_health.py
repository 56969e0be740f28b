"""Health of the station (issue 13, items 4 and 9): a failing disk, a write that keeps failing, a low
disk and a dead worker show in ``/healthz`` (503 with reasons), ``/metrics`` and the snapshot, and
new episodes are refused while the recorder cannot record. Episode rows can say "failed", also
in a database written before that status existed."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from robot_adapters.fake import FakeAdapter
from server.core.episode_format import EPISODE_SUFFIX, EpisodeSource
from server.core.episode_reader import read_episode
from server.lab.app import create_app
from server.lab.context import LabConfig, LabContext, record_episode_event
from server.lab.db import Base, Database, EpisodeRow, EpisodeStatus
from server.station.loop_types import TickObserver
from server.station.metrics import LoopMetrics
from server.station.recorder import EpisodeEvent
from server.station.recorder_health import PROBE_PREFIX, RecorderConfig, remove_stale_probes, self_check
from server.station.settings import BrokerConfig, LoopConfig, ServerSettings, StationConfig
from server.station.station import RecorderUnavailable, Station, StationError
from tests.faults.recording_harness import Disk, InjectedDisk, injected_disk, small_disk
from tests.faults.test_recording_faults import run_ticks, wait_for
from tests.postgres_server import postgres_url
from tests.server.fakes import ScriptedPolicy
from tests.server.lab.conftest import STAFF_TOKEN, ok

__all__ = ["injected_disk", "postgres_url", "small_disk"]  # fixtures, used by name
COLLECTION = EpisodeSource.COLLECTION
FIXTURES = Path(__file__).parent / "fixtures"


def sim_station(directory: Path, recorder: RecorderConfig | None = None) -> Station:
    config = StationConfig(
        loop=LoopConfig(realtime=False),
        broker=BrokerConfig(synchronous=True),
        recorder_dir=directory,
        flush_interval_s=0.05,
        recorder=recorder or RecorderConfig(probe_interval_s=0.1),
    )
    return Station(config, FakeAdapter(), ScriptedPolicy())


def test_a_full_disk_shows_everywhere_refuses_new_episodes_and_the_footer_lands_later(
    small_disk: Disk,
) -> None:
    directory = small_disk.root / "episodes"
    station = sim_station(directory)
    metrics = LoopMetrics()
    metrics.watch_recorder(station.recorder.health)
    station.start()
    try:
        station.start_episode(episode_id="ep1", task="reach", seed=1, source=COLLECTION, metadata={})
        run_ticks(station, 20)
        assert station.sync_recorder()
        small_disk.fill()
        deadline = time.monotonic() + 10.0
        while not station.recorder.health().disk_full:
            assert time.monotonic() < deadline, "the recorder never noticed the full disk"
            run_ticks(station, 5)
        run_ticks(station, 2)  # a snapshot published after the recorder noticed
        health = station.health()
        assert not health.ok and any("disk full" in reason for reason in health.reasons)
        assert "disk full" in station.snapshot().recorder_error
        text = metrics.render().decode()
        assert "blendagger_recorder_disk_full 1.0" in text and "blendagger_recorder_healthy 0.0" in text
        assert station.recorder.health().pending_ticks > 0
        sent = station.stop_episode().n_ticks  # its footer waits for space, with the pending ticks
        with pytest.raises(RecorderUnavailable, match="disk full"):
            station.start_episode(episode_id="ep2", task="reach", seed=2, source=COLLECTION, metadata={})
        assert not (directory / "ep2.episode").exists()
        small_disk.free()
        wait_for(lambda: station.recorder.outcome("ep1") == ("stopped", sent), what="the footer")
        wait_for(lambda: station.recorder.health().ok, what="a healthy recorder")
        station.start_episode(episode_id="ep2", task="reach", seed=2, source=COLLECTION, metadata={})
        run_ticks(station, 10)
        station.stop_episode()
        text = metrics.render().decode()
        assert "blendagger_recorder_disk_full 0.0" in text and "blendagger_recorder_healthy 1.0" in text
        assert "blendagger_recorder_failures_total 0.0" in text
    finally:
        station.close()
    first = read_episode(directory / "ep1.episode")
    np.testing.assert_array_equal(first.columns["tick"], np.arange(sent))
    assert first.footer is not None and first.footer.reason == "stopped"
    assert read_episode(directory / "ep2.episode").n_ticks == 10


def test_a_write_that_keeps_failing_fails_the_episode_keeping_its_good_records(
    injected_disk: InjectedDisk,
) -> None:
    directory = injected_disk.root / "episodes"
    station = sim_station(directory, RecorderConfig(max_unwritten_s=0.3, probe_interval_s=0.1))
    station.start()
    try:
        station.start_episode(episode_id="eio", task="reach", seed=1, source=COLLECTION, metadata={})
        run_ticks(station, 40)
        injected_disk.mode = "eio"
        deadline = time.monotonic() + 10.0
        while station.episode_running:  # the loop ends it once the recorder gives up on it
            assert time.monotonic() < deadline, "the episode never failed"
            run_ticks(station, 5)
        kind, on_disk = station.recorder.outcome("eio") or ("", -1)
        assert kind == "failed" and on_disk > 0
        assert not station.recorder.health().ok  # its self-check fails while the disk does
        with pytest.raises(StationError, match="self-check"):
            station.start_episode(episode_id="refused", task="reach", seed=2, source=COLLECTION, metadata={})
        injected_disk.mode = "ok"
        wait_for(lambda: station.recorder.health().ok, what="the self-check to pass")
        assert "recording of episode eio failed" in station.recorder.health().last_failure
        station.start_episode(episode_id="next", task="reach", seed=3, source=COLLECTION, metadata={})
        run_ticks(station, 10)
        station.stop_episode()
        assert station.recorder.health().last_failure == ""
    finally:
        station.close()
    failed = read_episode(directory / "eio.episode")
    assert failed.n_ticks == on_disk and failed.truncated_bytes == 0
    np.testing.assert_array_equal(failed.columns["tick"], np.arange(on_disk))
    assert read_episode(directory / "next.episode").n_ticks == 10
    assert not (directory / "refused.episode").exists()


@pytest.fixture
def app(
    tmp_path: Path, request: pytest.FixtureRequest
) -> Iterator[tuple[TestClient, Station, ScriptedPolicy]]:
    recorder: RecorderConfig = getattr(request, "param", RecorderConfig())
    policy = ScriptedPolicy()
    holder: list[Station] = []

    def factory(observer: TickObserver) -> Station:
        config = StationConfig(recorder_dir=tmp_path / "episodes", recorder=recorder)
        holder.append(Station(config, FakeAdapter(), policy, observer=observer))
        return holder[0]

    settings = ServerSettings(var_dir=tmp_path / "var", staff_token=STAFF_TOKEN)
    headers = {"Authorization": f"Bearer {STAFF_TOKEN}"}
    with TestClient(create_app(settings, factory), headers=headers) as client:
        yield client, holder[0], policy


def test_healthz_degrades_while_the_worker_is_down_and_recovers(
    app: tuple[TestClient, Station, ScriptedPolicy],
) -> None:
    client, station, policy = app
    assert client.get("/healthz").json()["status"] == "ok"
    ok(client.post("/api/station/episode/start", json={"episode_id": "w"}))
    wait_for(lambda: station.snapshot().episode_tick > 10, what="ticks")
    policy.down()
    wait_for(lambda: client.get("/healthz").status_code == 503, what="/healthz to degrade")
    body = client.get("/healthz").json()
    assert body["status"] == "degraded" and not body["worker"]["ok"]
    assert any("policy" in reason for reason in body["reasons"])
    policy.up()
    wait_for(lambda: client.get("/healthz").status_code == 200, what="/healthz to recover")
    assert client.get("/healthz").json()["reasons"] == []


@pytest.mark.parametrize(
    "app", [RecorderConfig(min_free_bytes=2**62, min_free_fraction=0.999)], indirect=True
)
def test_healthz_degrades_below_the_free_space_threshold_and_episodes_are_refused(
    app: tuple[TestClient, Station, ScriptedPolicy],
) -> None:
    client, station, _ = app
    health = client.get("/healthz")
    assert health.status_code == 503
    assert any("recording disk low" in reason for reason in health.json()["reasons"])
    assert health.json()["recorder"]["free_bytes"] > 0
    refused = client.post("/api/station/episode/start", json={"episode_id": "low"})
    assert refused.status_code in (409, 503) and "recording disk low" in refused.text
    assert not station.episode_running and not station.recorder.path_for("low").exists()
    assert "recording disk low" in station.snapshot().recorder_error


def test_an_episode_row_can_fail_in_a_database_written_before_failed_existed(tmp_path: Path) -> None:
    var = tmp_path / "var"
    var.mkdir()
    with sqlite3.connect(var / "blendagger.db") as connection:
        connection.executescript((FIXTURES / "lab_schema1.sql").read_text())
    lab = LabContext.open(LabConfig(var_dir=var, staff_token=STAFF_TOKEN))
    try:
        path = tmp_path / "new.episode"
        record_episode_event(lab.db, EpisodeEvent("started", "new", path, metadata={"source": "collection"}))
        record_episode_event(lab.db, EpisodeEvent("failed", "new", path, n_ticks=7, reason="OSError: EIO"))
        with lab.db.transaction() as session:
            new, old = session.get(EpisodeRow, "new"), session.get(EpisodeRow, "old-1")
            assert new is not None and new.status == EpisodeStatus.FAILED and new.n_ticks == 7
            assert new.end_reason == "OSError: EIO"
            assert old is not None and old.status == EpisodeStatus.COMPLETE and old.n_ticks == 42
    finally:
        lab.close()
    with sqlite3.connect(var / "blendagger.db") as connection:
        assert connection.execute("SELECT version FROM schema_version").fetchone() == (2,)


def test_an_episode_row_can_fail_after_upgrading_a_postgresql_database(postgres_url: str) -> None:
    db = Database(postgres_url)
    Base.metadata.drop_all(db.engine)
    try:
        db.create_all()
        with db.engine.begin() as connection:  # what schema 1 created: the status CHECK without "failed"
            connection.exec_driver_sql("ALTER TABLE episodes DROP CONSTRAINT episodestatus_values")
            connection.exec_driver_sql(
                "ALTER TABLE episodes ADD CONSTRAINT episodestatus_values "
                "CHECK (status IN ('running', 'complete', 'interrupted', 'discarded'))"
            )
            connection.exec_driver_sql("UPDATE schema_version SET version = 1")
        db.create_all()  # upgrades in place
        record_episode_event(db, EpisodeEvent("failed", "pg", Path("pg.episode"), n_ticks=3, reason="EIO"))
        with db.transaction() as session:
            row = session.get(EpisodeRow, "pg")
            assert row is not None and row.status == EpisodeStatus.FAILED and row.n_ticks == 3
    finally:
        Base.metadata.drop_all(db.engine)
        db.dispose()


def test_a_live_recorders_probe_is_not_removed_by_another(tmp_path: Path) -> None:
    """Evaluation workers record into one folder: one's start removed the other's probe mid-check,
    whose self-check then failed (FileNotFoundError) and refused every episode."""

    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        live = tmp_path / f"{PROBE_PREFIX}{sleeper.pid}{EPISODE_SUFFIX}"
        live.write_bytes(b"")
        dead_pid = subprocess.run(
            [sys.executable, "-c", "import os; print(os.getpid())"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dead = tmp_path / f"{PROBE_PREFIX}{dead_pid}{EPISODE_SUFFIX}"
        dead.write_bytes(b"")
        remove_stale_probes(tmp_path)
        assert live.exists() and not dead.exists()
    finally:
        sleeper.kill()
        sleeper.wait()
    assert self_check(tmp_path / "removed" / "under" / "us") == ""
