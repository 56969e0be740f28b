"""Cameras: pixel stamps, resizing, configs, staleness, and the fake camera through the
capture thread (order, age, latest-wins, failure and reconnect, stalls, lag, bad images)."""

from __future__ import annotations

import itertools
import subprocess
import sys
import time
from collections.abc import Iterator

import numpy as np
import pytest

from robot_adapters.cameras import (
    CameraFault,
    CameraNotConnected,
    CameraSpec,
    CameraState,
    CaptureConfig,
    FakeCameraConfig,
    FakeFrameSource,
    Frame,
    FrameSource,
    MujocoCameraConfig,
    OpenCVConfig,
    RawCapture,
    RealSenseConfig,
    StampUnreadable,
    ThreadedCamera,
    center_crop_to_aspect,
    draw_stamp,
    fit_to_resolution,
    is_stale,
    make_frame_source,
    read_stamp,
    stale_limit_s,
)
from tests.robot_adapters.camera_helpers import collect, wait_until

cv2 = pytest.importorskip("cv2")

FAST_RECONNECT = CaptureConfig(reconnect_initial_s=0.05, reconnect_max_s=0.2)


@pytest.fixture
def fake() -> FakeFrameSource:
    return FakeFrameSource(FakeCameraConfig(name="front", width_px=160, height_px=120, fps=30.0))


@pytest.fixture
def fake_camera(fake: FakeFrameSource) -> Iterator[ThreadedCamera]:
    camera = ThreadedCamera(fake, FAST_RECONNECT)
    camera.connect()
    yield camera
    camera.close()


# ---------------------------------------------------------------------- stamps and resizing


def test_importing_the_package_loads_no_camera_library() -> None:
    code = (
        "import sys, robot_adapters.cameras; "
        "print(sorted(m for m in ('cv2', 'mujoco', 'pyrealsense2', 'av') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_stamp_round_trip_and_damage() -> None:
    image = np.zeros((48, 64, 3), dtype=np.uint8)
    draw_stamp(image, 123_456, 98_765.432_1)
    stamp = read_stamp(image)
    assert stamp.number == 123_456 and stamp.time_s == pytest.approx(98_765.432_1, abs=1e-6)
    image[:4, :8] = 255 - image[:4, :8]  # flip one cell
    with pytest.raises(StampUnreadable):
        read_stamp(image)
    with pytest.raises(StampUnreadable):
        read_stamp(np.full((48, 64, 3), 128, dtype=np.uint8))
    with pytest.raises(ValueError):
        draw_stamp(np.zeros((10, 10, 3), dtype=np.uint8), 1, 0.0)
    with pytest.raises(ValueError):
        draw_stamp(image, -1, 0.0)


def test_stamp_survives_jpeg_and_downscale() -> None:
    image = np.full((240, 320, 3), 90, dtype=np.uint8)
    draw_stamp(image, 4242, 12.5)
    ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 60])
    assert ok
    small = fit_to_resolution(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), 80, 60)
    assert small.shape == (60, 80, 3)
    assert read_stamp(small).number == 4242


def test_center_crop_keeps_the_middle() -> None:
    columns = np.tile(np.arange(8, dtype=np.uint8)[None, :, None], (4, 1, 3))  # (4, 8, 3), value = column
    square = center_crop_to_aspect(columns, 1, 1)
    assert square.shape == (4, 4, 3) and list(square[0, :, 0]) == [2, 3, 4, 5]
    rows = np.tile(np.arange(8, dtype=np.uint8)[:, None, None], (1, 4, 3))  # (8, 4, 3), value = row
    wide = center_crop_to_aspect(rows, 2, 1)
    assert wide.shape == (2, 4, 3) and list(wide[:, 0, 0]) == [3, 4]
    with pytest.raises(ValueError):
        center_crop_to_aspect(rows, 0, 1)


def test_fit_to_resolution_averages_pixel_areas() -> None:
    image = np.zeros((4, 6, 3), dtype=np.uint8)
    image[:, 1:3] = 200  # after the centre crop to 4x4 (columns 1..4), the left half is 200
    out = fit_to_resolution(image, 2, 2)
    assert out.shape == (2, 2, 3) and out.dtype == np.uint8
    assert list(out[:, 0, 0]) == [200, 200] and list(out[:, 1, 0]) == [0, 0]
    assert fit_to_resolution(image, 6, 4) is image


def test_configs_reject_bad_values() -> None:
    with pytest.raises(ValueError):
        CameraSpec("front", 0, 10, 30.0)
    with pytest.raises(ValueError):
        CameraSpec("bad name!", 10, 10, 30.0)
    with pytest.raises(ValueError):
        CameraSpec("front", 10, 10, float("nan"))
    with pytest.raises(ValueError):
        CaptureConfig(output_width_px=128)
    with pytest.raises(ValueError):
        CaptureConfig(reconnect_initial_s=2.0, reconnect_max_s=1.0)
    with pytest.raises(ValueError):
        OpenCVConfig(fourcc="MJPEG")
    with pytest.raises(ValueError):
        OpenCVConfig(device=-1)
    with pytest.raises(ValueError):
        FakeCameraConfig(width_px=8, height_px=8)
    with pytest.raises(ValueError):
        RealSenseConfig(fps=29.97)
    with pytest.raises(ValueError, match="mujoco_state"):
        make_frame_source(MujocoCameraConfig())


def test_staleness_helpers() -> None:
    assert stale_limit_s(1 / 30) == pytest.approx(0.1)
    frame = Frame("front", 0, np.zeros((2, 2, 3), np.uint8), captured_monotonic_s=10.0, captured_wall_s=0.0)
    assert frame.age_s(10.25) == pytest.approx(0.25)
    assert not is_stale(frame, 0.3, now_monotonic_s=10.25)
    assert is_stale(frame, 0.2, now_monotonic_s=10.25)
    assert is_stale(None, 1.0)
    with pytest.raises(ValueError):
        is_stale(frame, 0.0)
    with pytest.raises(ValueError):
        stale_limit_s(0.0)


# ---------------------------------------------------------------------- fake camera + capture thread


def test_fake_frames_decode_to_their_number_and_time_in_order(fake_camera: ThreadedCamera) -> None:
    seen = collect(fake_camera, 0.8)
    assert len(seen) >= 10  # ~24 at 30 Hz; a loaded machine may skip some
    numbers = [read_stamp(frame.image).number for frame, _ in seen]
    assert numbers == sorted(set(numbers))  # strictly increasing
    for frame, _ in seen:
        stamp = read_stamp(frame.image)
        assert stamp.time_s == pytest.approx(frame.captured_monotonic_s, abs=1e-6)
        assert frame.device_timestamp_s == pytest.approx(stamp.number / 30.0)
        assert frame.image.shape == (120, 160, 3)
    indices = [frame.index for frame, _ in seen]
    assert indices == sorted(set(indices))
    ages = sorted(age for _, age in seen)
    assert ages[len(ages) // 2] < 0.05 and ages[-1] < 0.5
    status = fake_camera.status()
    assert status.state is CameraState.STREAMING and status.errors == 0 and status.reason == ""
    with pytest.raises(ValueError):  # frames are shared read-only: nobody can alter recorded pixels
        seen[0][0].image[0, 0] = 0


def test_slow_consumer_gets_the_newest_frame_and_drops_are_counted(fake_camera: ThreadedCamera) -> None:
    taken: list[Frame] = []
    for _ in range(4):
        time.sleep(0.3)
        frame = fake_camera.latest()
        assert frame is not None
        taken.append(frame)
        assert frame.age_s() < 0.2  # newest, not the frame that was current 0.3 s ago
    assert all(b.index - a.index >= 4 for a, b in itertools.pairwise(taken))
    status = fake_camera.status()
    distinct = len({frame.index for frame in taken})
    latest = fake_camera.latest()
    assert latest is not None
    # Every captured frame was taken, dropped, or is the newest one not yet taken.
    assert status.frames_captured - distinct - status.frames_dropped in (0, 1, 2)
    assert status.frames_dropped >= 20


def test_failing_camera_is_reported_failed_goes_stale_and_reconnects(
    fake: FakeFrameSource, fake_camera: ThreadedCamera
) -> None:
    before = fake_camera.wait_for_frame(2.0)
    fake.fail("cable pulled")
    wait_until(lambda: fake_camera.status().state is CameraState.FAILED)
    status = fake_camera.status()
    assert "cable pulled" in status.reason and status.errors >= 1
    last = fake_camera.latest()
    assert last is not None and last.index >= before.index
    age_first = last.age_s()
    time.sleep(0.4)
    stale = fake_camera.latest()
    assert stale is last and stale.age_s() > age_first + 0.3
    assert is_stale(stale, stale_limit_s(1 / 30))
    assert fake_camera.status().errors >= 2  # reopens were tried (and failed) with backoff
    fake.recover()
    fresh = fake_camera.wait_for_frame(3.0, after_index=last.index)
    status = fake_camera.status()
    assert status.state is CameraState.STREAMING and status.reason == ""
    assert status.reconnects >= 1 and fake.opens >= 2
    assert fresh.age_s() < 0.2 and read_stamp(fresh.image).number > read_stamp(last.image).number


def test_paused_camera_stays_connected_but_its_frame_goes_stale(
    fake: FakeFrameSource, fake_camera: ThreadedCamera
) -> None:
    fake_camera.wait_for_frame(2.0)
    fake.pause()
    time.sleep(0.15)
    frozen = fake_camera.latest()
    time.sleep(0.3)
    assert fake_camera.latest() is frozen and frozen is not None
    assert is_stale(frozen, 0.2) and fake_camera.status().state is CameraState.STREAMING
    fake.resume()
    fresh = fake_camera.wait_for_frame(2.0, after_index=frozen.index)
    assert not is_stale(fresh, 0.2)


def test_lagging_camera_delivers_old_frames(fake: FakeFrameSource, fake_camera: ThreadedCamera) -> None:
    fake.set_lag(0.25)
    first = fake_camera.wait_for_frame(2.0)
    frame = fake_camera.wait_for_frame(2.0, after_index=first.index + 1)
    assert frame.age_s() >= 0.25
    assert is_stale(frame, stale_limit_s(1 / 30))


def test_connect_raises_when_the_device_cannot_open(fake: FakeFrameSource) -> None:
    fake.fail("no such camera")
    camera = ThreadedCamera(fake)
    with pytest.raises(CameraFault, match="no such camera"):
        camera.connect()
    with pytest.raises(CameraNotConnected):
        camera.latest()
    with pytest.raises(CameraNotConnected):
        ThreadedCamera(FakeFrameSource()).latest()


def test_close_stops_the_thread(fake: FakeFrameSource) -> None:
    with ThreadedCamera(fake, CaptureConfig(output_width_px=64, output_height_px=64)) as camera:
        frame = camera.wait_for_frame(2.0)
        assert frame.image.shape == (64, 64, 3) and camera.spec.width == 64
    assert camera.status().state is CameraState.CLOSED
    assert camera._thread is not None and not camera._thread.is_alive()
    with pytest.raises(CameraNotConnected):
        camera.latest()
    with pytest.raises(CameraNotConnected):
        camera.connect()


class BadImageSource(FrameSource):
    """A real source whose device delivers float images: the camera must fail, not pass them on."""

    def __init__(self) -> None:
        self.reads = 0

    @property
    def spec(self) -> CameraSpec:
        return CameraSpec("bad", 32, 24, 30.0)

    def open(self) -> None:
        pass

    def read(self) -> RawCapture | None:
        self.reads += 1
        time.sleep(0.01)
        return RawCapture(np.zeros((24, 32, 3), np.float32), time.monotonic(), time.time())

    def close(self) -> None:
        pass


def test_bad_images_are_a_fault_not_a_frame() -> None:
    with ThreadedCamera(BadImageSource(), FAST_RECONNECT) as camera:
        wait_until(lambda: camera.status().errors >= 2)
        status = camera.status()
        assert status.state is CameraState.FAILED and "uint8" in status.reason
        assert camera.latest() is None
