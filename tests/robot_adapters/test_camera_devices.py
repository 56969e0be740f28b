"""Camera devices: the OpenCV backend on a video file the test writes with ``cv2.VideoWriter``
(the same ``cv2.VideoCapture`` path a UVC webcam goes through), missing devices, and the
RealSense backend's errors without a device."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robot_adapters.cameras import (
    CameraDependencyMissing,
    CameraEndOfStream,
    CameraNotFound,
    CameraState,
    CaptureConfig,
    OpenCVConfig,
    OpenCVFrameSource,
    RealSenseConfig,
    RealSenseFrameSource,
    ThreadedCamera,
    draw_stamp,
    read_stamp,
)
from tests.robot_adapters.camera_helpers import collect, wait_until

cv2 = pytest.importorskip("cv2")


def write_stamped_video(path: Path, frames: int, width: int = 256, height: int = 192) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (width, height))
    assert writer.isOpened(), "this OpenCV build cannot write MJPG .avi"
    for number in range(frames):
        image = np.full((height, width, 3), 70, dtype=np.uint8)
        image[height // 2 :, :, 0] = 200  # red bottom half: checks RGB order after reading
        draw_stamp(image, number, number / 30.0)
        writer.write(image[:, :, ::-1].copy())  # VideoWriter takes BGR
    writer.release()


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("video") / "stamped.avi"
    write_stamped_video(path, 40)
    return path


def test_opencv_source_reads_a_video_file_in_order(video: Path) -> None:
    source = OpenCVFrameSource(OpenCVConfig(name="file", device=str(video), width_px=256, height_px=192))
    source.open()
    try:
        assert source.native_size == (256, 192)
        numbers, media_times = [], []
        for _ in range(40):
            raw = source.read()
            assert raw is not None and raw.image.shape == (192, 256, 3)
            numbers.append(read_stamp(raw.image).number)
            media_times.append(raw.device_timestamp_s or 0.0)
            assert raw.image[-1, 0, 0] > 150 and raw.image[-1, 0, 2] < 120  # RGB, not BGR
        assert numbers == list(range(40))
        assert media_times == sorted(media_times)
        with pytest.raises(CameraEndOfStream, match="ended after 40 frames"):
            source.read()
    finally:
        source.close()


def test_opencv_camera_resizes_and_keeps_order(video: Path) -> None:
    config = OpenCVConfig(name="file", device=str(video), width_px=256, height_px=192)
    capture = CaptureConfig(output_width_px=128, output_height_px=96)
    with ThreadedCamera(OpenCVFrameSource(config), capture) as camera:
        seen = collect(camera, 2.0)
        wait_until(lambda: camera.status().state is CameraState.ENDED)
        assert "ended" in camera.status().reason
        with pytest.raises(CameraEndOfStream):
            camera.wait_for_frame(0.5, after_index=seen[-1][0].index)
    numbers = [read_stamp(frame.image).number for frame, _ in seen]
    assert all(frame.image.shape == (96, 128, 3) for frame, _ in seen)
    assert numbers == sorted(set(numbers)) and numbers[-1] == 39 and len(numbers) >= 20
    # Paced at the file's 30 Hz: 40 frames take about 1.3 s of capture time.
    span_s = seen[-1][0].captured_monotonic_s - seen[0][0].captured_monotonic_s
    assert span_s == pytest.approx((numbers[-1] - numbers[0]) / 30.0, abs=0.25)


def test_opencv_file_loops_and_crops_to_a_square(video: Path) -> None:
    config = OpenCVConfig(name="file", device=str(video), pace_file=False, loop_file=True)
    capture = CaptureConfig(output_width_px=64, output_height_px=64)
    source = OpenCVFrameSource(config)
    with ThreadedCamera(source, capture) as camera:
        wait_until(lambda: camera.status().frames_captured > 90)
        frame = camera.latest()
        assert frame is not None and frame.image.shape == (64, 64, 3)
        assert camera.status().state is CameraState.STREAMING


def test_opencv_missing_file_or_device_is_not_found(tmp_path: Path) -> None:
    with pytest.raises(CameraNotFound, match="does not exist"):
        ThreadedCamera(OpenCVFrameSource(OpenCVConfig(device=str(tmp_path / "none.avi")))).connect()
    with pytest.raises(CameraNotFound, match="/dev/video"):
        ThreadedCamera(OpenCVFrameSource(OpenCVConfig(device="/dev/video99"))).connect()


def test_realsense_without_device_or_library_says_what_to_do() -> None:
    camera = ThreadedCamera(RealSenseFrameSource(RealSenseConfig(name="wrist")))
    try:
        import pyrealsense2  # noqa: F401
    except ImportError:
        with pytest.raises(CameraDependencyMissing, match=r"pip install -e '\.\[realsense\]'"):
            camera.connect()
    else:  # the library loads; this machine has no RealSense attached
        with pytest.raises(CameraNotFound, match="no RealSense device found"):
            camera.connect()
