"""Cameras in the station, through the whole server: ``examples/stations/xarm_fake.toml`` (the xArm
adapter on its SDK fake, two fake 128x128 cameras), the real app over a ``TestClient``, the real
30 Hz loop on its thread and the station file's own policy (the xArm holds still; teleop).

The cameras are the station file's (``CameraSetup`` -> backend config -> ``ThreadedCamera``);
the test keeps the fake frame sources to pause or fail one mid-episode, as an unplugged or frozen
camera would. Checked: the loop holds as soon as a frame is older than the limit (no tick
commands the robot with an older frame), the snapshot, ``/healthz`` and ``/metrics`` name the
camera, control resumes when frames come again, and the recorded frames are in order.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from robot_adapters.cameras import FakeFrameSource, ThreadedCamera, make_frame_source, read_stamp
from server.cli.station_build import build_adapter, build_policy
from server.cli.station_file import load_station_file
from server.core.episode_format import Episode
from server.core.episode_reader import read_episode
from server.lab.app import create_app
from server.station.camera_hub import CameraHub
from server.station.loop_types import TickObserver
from server.station.station import Station

STATION_FILE = Path(__file__).resolve().parents[2] / "examples" / "stations" / "xarm_fake.toml"
STAFF = "camera-station-staff-token-0123456789"
HEADERS = {"Authorization": f"Bearer {STAFF}"}
PERIOD_S = 1 / 30


@dataclass
class CameraStation:
    client: TestClient
    station: Station
    sources: dict[str, FakeFrameSource]

    @property
    def limit_s(self) -> float:
        assert self.station.cameras is not None
        return self.station.cameras.stale_limit_s

    def state(self) -> dict[str, Any]:
        reply = self.client.get("/api/station", headers=HEADERS)
        assert reply.status_code == 200, reply.text
        state: dict[str, Any] = reply.json()
        return state

    def wait(self, condition: Callable[[dict[str, Any]], bool], timeout_s: float = 10.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self.state()
            if condition(state):
                return state
            time.sleep(0.01)
        raise AssertionError(f"station state not reached within {timeout_s} s: {self.state()}")

    def start(self, episode_id: str) -> Any:
        return self.client.post(
            "/api/station/episode/start", json={"episode_id": episode_id}, headers=HEADERS
        )

    def stop(self) -> dict[str, Any]:
        reply = self.client.post("/api/station/episode/stop", json={}, headers=HEADERS)
        assert reply.status_code == 200, reply.text
        summary: dict[str, Any] = reply.json()
        return summary

    def episode(self, episode_id: str) -> Episode:
        assert self.station.sync_recorder()
        return read_episode(self.station.recorder.path_for(episode_id))


@pytest.fixture
def camera_station(tmp_path: Path) -> Iterator[CameraStation]:
    setup = load_station_file(STATION_FILE)
    setup = dataclasses.replace(
        setup,
        policy="scripted",  # the xArm holds still: teleop before any policy is trained
        station=dataclasses.replace(setup.station, recorder_dir=tmp_path / "episodes"),
        server=dataclasses.replace(setup.server, var_dir=tmp_path / "var", staff_token=STAFF),
    )
    assert [c.name for c in setup.cameras] == ["external", "wrist"]
    sources = {c.name: make_frame_source(c.frame_source_config()) for c in setup.cameras}
    cameras = [
        ThreadedCamera(sources[c.name], c.capture_config()) for c in setup.cameras
    ]  # what build_cameras makes, with the sources kept
    adapter = build_adapter(setup)
    policy = build_policy(setup, adapter, None)
    holder: list[Station] = []

    def factory(observer: TickObserver) -> Station:
        hub = CameraHub(cameras, setup.station.camera_stale_s)
        holder.append(Station(setup.station, adapter, policy, observer=observer, cameras=hub))
        return holder[0]

    with TestClient(create_app(setup.server, factory)) as client:
        fakes = {name: source for name, source in sources.items() if isinstance(source, FakeFrameSource)}
        yield CameraStation(client, holder[0], fakes)


def _ages(episode: Episode) -> np.ndarray:
    """(T, cameras) the age of each frame the loop used [s]."""
    return np.stack([episode.image_age_s[k] for k in episode.header.camera_keys], axis=1)


def test_the_station_file_cameras_are_observations_and_recorded(camera_station: CameraStation) -> None:
    cams = camera_station
    assert cams.limit_s == pytest.approx(3 * PERIOD_S)  # the default: three control periods
    assert cams.start("ep-1").status_code == 200
    cams.wait(lambda s: s["episode_tick"] >= 45)
    cams.stop()
    episode = cams.episode("ep-1")
    assert episode.header.format_version == 2
    assert episode.header.camera_keys == ("external_image", "wrist_image")
    assert episode.header.observation_shapes["wrist_image"] == (128, 128, 3)
    assert episode.header.metadata["cameras"] == ["external", "wrist"]
    for key in episode.header.camera_keys:
        frames = episode.observation[key]  # (T, 128, 128, 3) decoded JPEG
        assert frames.dtype == np.uint8 and frames.shape == (episode.n_ticks, 128, 128, 3)
        numbers = np.array([read_stamp(image).number for image in frames])
        assert np.all(np.diff(numbers) >= 0) and numbers[-1] - numbers[0] >= 30  # in order, moving
        index = episode.image_frame_index[key]
        assert np.array_equal(np.diff(numbers) > 0, np.diff(index) > 0)  # a new frame <=> a new stamp
    assert not episode.columns["holding"][1:].any()
    assert _ages(episode).max() <= cams.limit_s


def test_a_stopped_camera_holds_the_robot_within_the_limit_and_control_resumes(
    camera_station: CameraStation,
) -> None:
    cams = camera_station
    assert cams.start("ep-stale").status_code == 200
    cams.wait(lambda s: s["episode_tick"] >= 15 and not s["holding"])
    cams.sources["wrist"].pause()  # the camera stops delivering; its last frame ages
    held = cams.wait(lambda s: bool(s["stale_cameras"]), timeout_s=2.0)
    assert held["holding"] and held["stale_cameras"] == ["wrist"]
    assert "camera wrist is stale" in held["hold_reason"] and "camera wrist" in held["camera_error"]
    health = cams.client.get("/healthz")
    assert health.status_code == 503 and health.json()["cameras"] == {"ok": False, "stale": ["wrist"]}
    assert any("camera wrist" in reason for reason in health.json()["reasons"])
    metrics = cams.client.get("/metrics").text
    assert 'blendagger_camera_stale_ticks_total{camera="wrist"}' in metrics
    assert 'blendagger_camera_frame_age_seconds_count{camera="external"}' in metrics
    time.sleep(0.3)
    cams.sources["wrist"].resume()
    resumed = cams.wait(lambda s: not s["stale_cameras"] and not s["holding"], timeout_s=5.0)
    assert resumed["camera_error"] == ""
    start = resumed["episode_tick"]
    cams.wait(lambda s: s["episode_tick"] >= start + 15)
    assert cams.client.get("/healthz").status_code == 200
    cams.stop()

    episode = cams.episode("ep-stale")
    ages, holding = _ages(episode), episode.columns["holding"].astype(bool)
    # No tick commanded the robot with a frame older than the limit; every such tick held.
    assert ages[~holding].max() <= cams.limit_s
    stale = (ages > cams.limit_s).any(axis=1)
    assert stale.sum() >= 5 and holding[stale].all()
    first = int(np.argmax(stale))
    assert ages[first, 1] <= cams.limit_s + 3 * PERIOD_S  # held at the first tick past the limit
    assert not holding[-10:].any()  # and moving again after it
    assert episode.footer is not None
    assert "camera stale: wrist" in episode.footer.metadata["hold_reasons"]
    assert episode.footer.metadata["camera_stale_ticks"] == int(stale.sum())
    wrist = np.array([read_stamp(image).number for image in episode.observation["wrist_image"]])
    assert np.all(np.diff(wrist) >= 0)
    assert np.diff(wrist).max() >= 8  # the exposures while paused were never delivered


def test_a_failed_camera_holds_at_once_and_its_reconnect_resumes_control(
    camera_station: CameraStation,
) -> None:
    cams = camera_station
    assert cams.start("ep-fail").status_code == 200
    cams.wait(lambda s: s["episode_tick"] >= 15 and not s["holding"])
    cams.sources["external"].fail("USB cable pulled")
    held = cams.wait(lambda s: bool(s["stale_cameras"]), timeout_s=2.0)
    assert held["holding"] and held["stale_cameras"] == ["external"]
    assert "camera external is failed: USB cable pulled" in held["hold_reason"]
    cams.sources["external"].recover()  # the capture thread reopens it with backoff
    cams.wait(lambda s: not s["stale_cameras"] and not s["holding"], timeout_s=5.0)
    cams.stop()
    assert cams.station.cameras is not None
    status = cams.station.cameras.status("external")
    assert status.errors >= 1 and status.reconnects >= 1


def test_no_episode_starts_while_a_camera_is_stale(camera_station: CameraStation) -> None:
    cams = camera_station
    cams.sources["external"].pause()
    idle = cams.wait(lambda s: bool(s["stale_cameras"]), timeout_s=2.0)
    assert idle["episode_state"] == "idle" and "camera external" in idle["camera_error"]
    refused = cams.start("ep-refused")
    assert refused.status_code == 409 and "camera external is stale" in refused.text
    assert not cams.station.recorder.path_for("ep-refused").exists()
    cams.sources["external"].resume()
    cams.wait(lambda s: not s["stale_cameras"], timeout_s=5.0)
    assert cams.start("ep-after").status_code == 200
    cams.stop()
