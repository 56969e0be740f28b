"""The camera hub on real capture threads over fake frame sources: what a tick gets, what is stale."""

from __future__ import annotations

import time

import numpy as np
import pytest

from robot_adapters.cameras import (
    CameraState,
    FakeCameraConfig,
    FakeFrameSource,
    ThreadedCamera,
    read_stamp,
)
from server.station.camera_hub import NO_FRAME_INDEX, CameraHub, CameraHubError, image_key
from tests.robot_adapters.camera_helpers import wait_until

LIMIT_S = 0.1


def _camera(name: str, fps: float = 30.0) -> tuple[FakeFrameSource, ThreadedCamera]:
    source = FakeFrameSource(FakeCameraConfig(name=name, width_px=64, height_px=48, fps=fps))
    return source, ThreadedCamera(source)


def test_a_tick_gets_every_cameras_newest_frame_with_its_age() -> None:
    (_, ext), (_, wrist) = _camera("external"), _camera("wrist")
    with CameraHub([ext, wrist], LIMIT_S) as hub:
        assert hub.names == ("external", "wrist")
        assert hub.observation_shapes == {"external_image": (48, 64, 3), "wrist_image": (48, 64, 3)}
        frames = hub.observation_images()
        assert set(frames.images) == {image_key("external"), image_key("wrist")}
        assert frames.stale == [] and frames.reason == ""
        for name in hub.names:
            image = frames.images[image_key(name)]
            assert image.shape == (48, 64, 3) and not image.flags.writeable  # shared, never copied
            latest = hub.latest(name)
            assert latest is not None and frames.frame_index[name] <= latest.index
            assert 0.0 <= frames.ages_s[name] <= LIMIT_S
            assert read_stamp(image).number >= 0
        now = time.monotonic() + 1.0  # the caller's clock: a second later every frame is stale
        assert hub.observation_images(now).stale == ["external", "wrist"]


def test_paused_failed_and_recovered_cameras() -> None:
    (ext_source, ext), (wrist_source, wrist) = _camera("external"), _camera("wrist")
    with CameraHub([ext, wrist], LIMIT_S) as hub:
        wrist_source.pause()
        wait_until(lambda: hub.observation_images().stale == ["wrist"], timeout_s=2.0)
        reason = hub.observation_images().reason
        assert reason.startswith("camera wrist is stale: its newest frame is ") and "(limit 100 ms)" in reason
        wrist_source.resume()
        wait_until(lambda: not hub.observation_images().stale, timeout_s=2.0)
        ext_source.fail("unplugged")
        wait_until(lambda: hub.observation_images().stale == ["external"], timeout_s=2.0)
        frames = hub.observation_images()
        assert frames.reason == "camera external is failed: unplugged"  # stale at once, whatever its age
        assert frames.frame_index["external"] >= 0  # the last frame is still there
        ext_source.recover()
        wait_until(lambda: not hub.observation_images().stale, timeout_s=3.0)
        assert hub.status("external").reconnects >= 1
    assert hub.latest("external") is None  # closed: nothing, not an exception
    assert hub.status("external").state is CameraState.CLOSED


def test_a_camera_that_cannot_open_stops_the_start_and_closes_the_others() -> None:
    (_, good), (bad_source, bad) = _camera("external"), _camera("wrist")
    bad_source.fail("no such device")
    hub = CameraHub([good, bad], LIMIT_S)
    with pytest.raises(CameraHubError, match="no such device"):
        hub.start()
    assert hub.status("external").state is CameraState.CLOSED


def test_a_camera_without_frames_fails_the_start_after_the_timeout() -> None:
    source, camera = _camera("slow")
    source.set_lag(5.0)  # its first frame would come 5 s after exposure
    hub = CameraHub([camera], LIMIT_S, first_frame_timeout_s=0.3)
    with pytest.raises(CameraHubError, match=r"no frame within 0\.3 s"):
        hub.start()


def test_a_hub_without_a_frame_reports_a_black_stale_image() -> None:
    source, camera = _camera("late")
    source.set_lag(5.0)
    camera.connect()
    try:
        frames = CameraHub([camera], LIMIT_S).observation_images()
        assert frames.stale == ["late"] and frames.reason == "camera late has no frame yet"
        assert frames.frame_index["late"] == NO_FRAME_INDEX and frames.ages_s["late"] == -1.0
        assert not np.asarray(frames.images["late_image"]).any()
    finally:
        camera.close()


def test_bad_hubs_are_refused() -> None:
    (_, a), (_, b) = _camera("same"), _camera("same")
    with pytest.raises(CameraHubError, match="repeated: same"):
        CameraHub([a, b], LIMIT_S)
    with pytest.raises(ValueError, match="stale_limit_s"):
        CameraHub([a], 0.0)
    with pytest.raises(KeyError, match="cameras: same"):
        CameraHub([a], LIMIT_S).status("other")
