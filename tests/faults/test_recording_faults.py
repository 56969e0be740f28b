"""Recording faults (issue 13, items 1, 4, 8): bad values, a full disk, any exception, provenance.

Each test reproduces a failure of the recorder as it was: a value the episode format cannot hold
killed the recorder thread silently; a transient full disk left a torn record behind good ones
(62 of 333 ticks readable); an unexpected exception stopped all recording while the API said
"running"; the header named the previous episode's checkpoint after a hot load.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from robot_adapters.fake import FakeAdapter
from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_episode
from server.core.policy import ActionChunk, Observation
from server.lab.app import create_app
from server.station.loop_types import TickObserver
from server.station.settings import BrokerConfig, LoopConfig, ServerSettings, StationConfig
from server.station.station import Station, StationError
from tests.faults.recording_harness import Disk, InjectedDisk, injected_disk, small_disk
from tests.server.fakes import ScriptedPolicy
from tests.server.lab.conftest import STAFF_TOKEN, new_round, ok

__all__ = ["injected_disk", "small_disk"]  # fixtures, used by name
COLLECTION = EpisodeSource.COLLECTION


def sim_station(directory: Path, policy: ScriptedPolicy | None = None) -> tuple[Station, FakeAdapter]:
    """A non-real-time station: the test ticks it; the recorder thread flushes every 50 ms."""
    config = StationConfig(
        loop=LoopConfig(realtime=False),
        broker=BrokerConfig(synchronous=True),
        recorder_dir=directory,
        flush_interval_s=0.05,
    )
    adapter = FakeAdapter()
    return Station(config, adapter, policy or ScriptedPolicy()), adapter


def run_ticks(station: Station, n: int, pause_s: float = 0.005) -> None:
    for _ in range(n):
        station.loop.tick()
        time.sleep(pause_s)


def wait_for(predicate: Callable[[], bool], timeout_s: float = 10.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what or predicate}"
        time.sleep(0.02)


def nested(depth: int) -> dict[str, Any]:
    value: dict[str, Any] = {}
    for _ in range(depth):
        value = {"d": value}
    return value


BAD_EPISODES = {
    "NUL in the id": {"episode_id": "a\x00b"},
    "100,000-character id": {"episode_id": "e" * 100_000},
    "id that climbs out": {"episode_id": "../escape"},
    "seed 2**64": {"seed": 2**64},
    "negative seed": {"seed": -1},
    "10**30 in metadata": {"metadata": {"big": 10**30}},
    "metadata nested 400 deep": {"metadata": nested(400)},
    "NaN in metadata": {"metadata": {"x": float("nan")}},
    "lone surrogate in metadata": {"metadata": {"s": "\ud800"}},
    "an object in metadata": {"metadata": {"o": object()}},
    "100,000-character task": {"task": "t" * 100_000},
}


@pytest.mark.parametrize("case", sorted(BAD_EPISODES))
def test_values_the_format_cannot_hold_are_refused_before_the_robot_moves(tmp_path: Path, case: str) -> None:
    directory = tmp_path / "episodes"
    station, adapter = sim_station(directory)
    station.start()
    try:
        request = {"episode_id": "bad", "task": "reach", "seed": 1, "metadata": {}, **BAD_EPISODES[case]}
        with pytest.raises(StationError):
            station.start_episode(source=COLLECTION, **request)
        assert not station.episode_running and adapter.seed is None  # the robot was never reset
        station.start_episode(episode_id="good", task="reach", seed=2, source=COLLECTION, metadata={})
        run_ticks(station, 20, 0.0)
        summary = station.stop_episode()
    finally:
        station.close()
    assert sorted(p.name for p in directory.iterdir()) == ["good.episode"]
    good = read_episode(directory / "good.episode")
    assert summary.n_ticks == good.n_ticks == 20
    assert good.footer is not None and good.footer.reason == "stopped"


@pytest.mark.parametrize("reason", ["\ud800", "r" * 1000, "line\nbreak"])
def test_a_stop_reason_the_footer_cannot_hold_is_refused_and_the_episode_goes_on(
    tmp_path: Path, reason: str
) -> None:
    directory = tmp_path / "episodes"
    station, _ = sim_station(directory)
    station.start()
    try:
        station.start_episode(episode_id="ep", task="reach", seed=1, source=COLLECTION, metadata={})
        run_ticks(station, 10, 0.0)
        with pytest.raises(StationError):
            station.stop_episode(reason)
        assert station.episode_running
        run_ticks(station, 10, 0.0)
        station.stop_episode("success")
    finally:
        station.close()
    episode = read_episode(directory / "ep.episode")
    assert episode.n_ticks == 20 and episode.footer is not None and episode.footer.reason == "success"


def test_a_full_disk_mid_episode_loses_no_tick_written_before_or_after(small_disk: Disk) -> None:
    directory = small_disk.root / "episodes"
    station, _ = sim_station(directory)
    station.start()
    try:
        station.start_episode(episode_id="full", task="reach", seed=1, source=COLLECTION, metadata={})
        run_ticks(station, 40)
        assert station.sync_recorder()
        small_disk.fill()
        run_ticks(station, 60)  # every flush meanwhile fails: a partial write, then ENOSPC
        if small_disk.injected is not None:
            assert small_disk.injected.n_partial_writes >= 1 and small_disk.injected.n_refused_writes >= 1
        small_disk.free()
        run_ticks(station, 40)
        summary = station.stop_episode()
    finally:
        station.close()
    episode = read_episode(directory / "full.episode")
    np.testing.assert_array_equal(episode.columns["tick"], np.arange(140))
    assert episode.truncated_bytes == 0 and summary.n_ticks == 140
    assert episode.footer is not None and episode.footer.reason == "stopped" and episode.footer.n_ticks == 140


class HotLoadablePolicy(ScriptedPolicy):
    """Stamps its chunks with the loaded checkpoint, as the worker does; ``load`` swaps it."""

    def __init__(self) -> None:
        super().__init__()
        self.checkpoint_id = "ckpt-A"
        self._spec = replace(self._spec, checkpoint_id="ckpt-A")  # what the worker said on connect

    def load(self, checkpoint_id: str) -> None:
        self.checkpoint_id = checkpoint_id

    def infer(self, history: list[Observation]) -> ActionChunk:
        return replace(super().infer(history), checkpoint_id=self.checkpoint_id)


def test_the_header_names_the_checkpoint_the_episode_starts_with(tmp_path: Path) -> None:
    directory = tmp_path / "episodes"
    policy = HotLoadablePolicy()
    station, _ = sim_station(directory, policy)
    station.start()
    try:
        station.start_episode(episode_id="before", task="reach", seed=1, source=COLLECTION, metadata={})
        run_ticks(station, 20, 0.0)
        station.stop_episode()
        policy.load("ckpt-B")  # a hot load between episodes
        station.start_episode(episode_id="after", task="reach", seed=2, source=COLLECTION, metadata={})
        run_ticks(station, 20, 0.0)
        station.stop_episode()
        forged = {"checkpoint_id": "forged", "policy": "forged"}  # provenance cannot be overridden
        station.start_episode(episode_id="forged", task="reach", seed=3, source=COLLECTION, metadata=forged)
        run_ticks(station, 5, 0.0)
        station.stop_episode()
    finally:
        station.close()
    before, after = read_episode(directory / "before.episode"), read_episode(directory / "after.episode")
    assert before.header.metadata["checkpoint_id"] == "ckpt-A"
    assert after.header.metadata["checkpoint_id"] == "ckpt-B"
    forged_header = read_episode(directory / "forged.episode").header
    assert (
        forged_header.metadata["checkpoint_id"] == "ckpt-B" and forged_header.metadata["policy"] == "scripted"
    )
    assert before.footer is not None and before.footer.metadata["checkpoint_ids"] == ["ckpt-A"]
    assert after.footer is not None and after.footer.metadata["checkpoint_ids"] == ["ckpt-B"]


@pytest.fixture
def served(tmp_path: Path, injected_disk: InjectedDisk) -> Iterator[tuple[TestClient, Station, InjectedDisk]]:
    """The real app around a real-time station recording on the injectable disk."""
    holder: list[Station] = []

    def factory(observer: TickObserver) -> Station:
        config = StationConfig(recorder_dir=injected_disk.root / "episodes", flush_interval_s=0.2)
        holder.append(Station(config, FakeAdapter(), ScriptedPolicy(), observer=observer))
        return holder[0]

    settings = ServerSettings(var_dir=tmp_path / "var", staff_token=STAFF_TOKEN)
    headers = {"Authorization": f"Bearer {STAFF_TOKEN}"}
    with TestClient(create_app(settings, factory), headers=headers) as client:
        yield client, holder[0], injected_disk


def _row(client: TestClient, episode_id: str) -> dict[str, Any]:
    response = client.get(f"/api/episodes/{episode_id}")
    return response.json() if response.status_code == 200 else {}


def test_any_exception_while_writing_fails_the_episode_visibly_and_recording_recovers(
    served: tuple[TestClient, Station, InjectedDisk],
) -> None:
    client, station, disk = served
    ok(client.post("/api/station/episode/start", json={"episode_id": "boom"}))
    wait_for(lambda: station.snapshot().episode_tick > 20, what="ticks")  # > 0.6 s: blocks on disk
    disk.mode = "raise"  # not an OSError: the old recorder thread died of it
    wait_for(lambda: _row(client, "boom").get("status") == "failed", what="the row to say failed")
    row = _row(client, "boom")
    episode = read_episode(station.recorder.path_for("boom"))
    assert row["has_file"] and row["n_ticks"] == episode.n_ticks > 0
    assert "RuntimeError" in row["end_reason"]
    np.testing.assert_array_equal(episode.columns["tick"], np.arange(episode.n_ticks))
    wait_for(lambda: not station.episode_running, what="the loop to end the failed episode")
    # While the fault lasts the recorder's self-check fails: not ok anywhere, new episodes refused.
    wait_for(lambda: client.get("/healthz").status_code == 503, what="/healthz to degrade")
    health = client.get("/healthz").json()
    assert health["status"] == "degraded" and any("recorder" in r for r in health["reasons"])
    metrics = client.get("/metrics").text
    assert "blendagger_recorder_failures_total 1.0" in metrics
    assert "blendagger_recorder_healthy 0.0" in metrics
    wait_for(lambda: "RuntimeError" in station.snapshot().recorder_error, what="the snapshot banner")
    refused = client.post("/api/station/episode/start", json={"episode_id": "refused"})
    assert refused.status_code == 503 and "recorder" in refused.text  # retry later, not a conflict
    assert refused.headers["retry-after"] == "5"
    assert not station.recorder.path_for("refused").exists()
    disk.mode = "ok"
    wait_for(lambda: client.get("/healthz").status_code == 200, what="/healthz to recover")
    ok(client.post("/api/station/episode/start", json={"episode_id": "after"}))
    wait_for(lambda: station.snapshot().episode_tick > 20, what="ticks")
    ok(client.post("/api/station/episode/stop", json={}))
    wait_for(lambda: _row(client, "after").get("status") == "complete", what="the row to say complete")
    after = read_episode(station.recorder.path_for("after"))
    assert _row(client, "after")["n_ticks"] == after.n_ticks > 20 and _row(client, "after")["has_file"]
    assert station.snapshot().recorder_error == ""


def test_bad_metadata_on_the_rounds_api_is_refused_and_recording_goes_on(
    served: tuple[TestClient, Station, InjectedDisk],
) -> None:
    client, station, _ = served
    round_id = new_round(client)["round"]["id"]
    for metadata in ({"big": 10**30}, nested(400), {"s": "x" * 100_000}):
        refused = client.post(f"/api/rounds/{round_id}/episodes", json={"metadata": metadata})
        assert 400 <= refused.status_code < 500, refused.text
        assert not station.episode_running
    running = [e for e in client.get("/api/episodes").json() if e["status"] == "running"]
    assert running == []
    started = ok(client.post(f"/api/rounds/{round_id}/episodes", json={"seed": 3}), 201)
    wait_for(lambda: station.snapshot().episode_tick > 20, what="ticks")
    stopped = ok(client.post(f"/api/episodes/{started['id']}/stop"))
    episode = read_episode(station.recorder.path_for(started["id"]))
    assert stopped["status"] == "complete" and stopped["has_file"]
    assert stopped["n_ticks"] == episode.n_ticks > 20
