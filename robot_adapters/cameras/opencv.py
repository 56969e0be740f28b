"""OpenCV cameras: UVC webcams through V4L2 (a device index or ``/dev/videoN``), video files
and stream URLs, all through ``cv2.VideoCapture``.

A live device is asked for the configured size, rate and FOURCC (``MJPG`` lets most UVC
cameras reach 30 Hz above 640x480) with a one-frame driver buffer, so the capture thread
always reads the newest image; what the device really gives is resized by the capture
thread. A video file is played at its own frame rate (``pace_file``) and either loops or
ends (``CameraEndOfStream``). Capture time is when ``read()`` returned; the device timestamp
is OpenCV's ``CAP_PROP_POS_MSEC`` (media time of a file, buffer time of a V4L2 frame).
"""

from __future__ import annotations

import logging
import os
import sys
import time
from dataclasses import dataclass
from typing import Any

from robot_adapters.cameras.base import (
    CameraEndOfStream,
    CameraFault,
    CameraNotConnected,
    CameraNotFound,
    CameraSpec,
    FrameSource,
    RawCapture,
    now_stamps,
)
from robot_adapters.cameras.resize import import_cv2

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OpenCVConfig:
    """``device``: an index (0 = /dev/video0), a /dev/video path, a video file or a URL."""

    name: str = "opencv"
    device: int | str = 0
    width_px: int = 640
    height_px: int = 480
    fps: float = 30.0
    fourcc: str | None = None  # e.g. "MJPG" or "YUYV"; None: the driver's default
    buffer_size: int = 1  # driver-side frames; 1 = always the newest
    pace_file: bool = True  # play a file at its frame rate, like a camera
    loop_file: bool = False  # at the end of a file: rewind (True) or end the stream

    @property
    def spec(self) -> CameraSpec:
        return CameraSpec(self.name, self.width_px, self.height_px, self.fps)

    def __post_init__(self) -> None:
        _ = self.spec  # validates name, size and rate
        if isinstance(self.device, bool) or (isinstance(self.device, int) and self.device < 0):
            raise ValueError(f"camera {self.name}: device index must be >= 0, got {self.device!r}")
        if isinstance(self.device, str) and not self.device.strip():
            raise ValueError(f"camera {self.name}: device path is empty")
        if self.fourcc is not None and len(self.fourcc) != 4:
            raise ValueError(
                f"camera {self.name}: fourcc must be 4 characters (MJPG, YUYV), got {self.fourcc!r}"
            )
        if self.buffer_size < 1:
            raise ValueError(f"camera {self.name}: buffer_size must be at least 1")

    @property
    def is_live_device(self) -> bool:
        return isinstance(self.device, int) or self.device.startswith("/dev/")

    @property
    def is_file(self) -> bool:
        return not self.is_live_device and "://" not in str(self.device)


class OpenCVFrameSource(FrameSource):
    def __init__(self, config: OpenCVConfig | None = None) -> None:
        self.config = config or OpenCVConfig()
        self._spec = self.config.spec
        self._capture: Any = None
        self._cv2: Any = None
        self._file_fps = self.config.fps
        self._t0_s = 0.0
        self._played = 0  # frames read from a file since open or the last rewind
        self.native_size: tuple[int, int] | None = None  # (width, height) the device delivers

    @property
    def spec(self) -> CameraSpec:
        return self._spec

    def open(self) -> None:
        cv2 = self._cv2 = import_cv2()
        device = self.config.device
        if self.config.is_file and not os.path.exists(str(device)):
            raise CameraNotFound(f"camera {self._spec.name}: video file {device!r} does not exist")
        api = cv2.CAP_V4L2 if self.config.is_live_device and sys.platform.startswith("linux") else cv2.CAP_ANY
        capture = cv2.VideoCapture(device, api)
        if not capture.isOpened():
            capture.release()
            raise CameraNotFound(self._not_found_message())
        if self.config.is_live_device:
            if self.config.fourcc is not None:
                capture.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*self.config.fourcc))
            capture.set(cv2.CAP_PROP_FRAME_WIDTH, self.config.width_px)
            capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self.config.height_px)
            capture.set(cv2.CAP_PROP_FPS, self.config.fps)
            capture.set(cv2.CAP_PROP_BUFFERSIZE, self.config.buffer_size)
        self.native_size = (
            int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        )
        if self.native_size != (self.config.width_px, self.config.height_px):
            log.info("camera %s: device gives %dx%d; frames are resized", self._spec.name, *self.native_size)
        file_fps = float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
        self._file_fps = file_fps if file_fps > 0 else self.config.fps
        self._capture = capture
        self._t0_s = time.monotonic()
        self._played = 0

    def read(self) -> RawCapture | None:
        if self._capture is None:
            raise CameraNotConnected(f"camera {self._spec.name}: open() first")
        cv2 = self._cv2
        if self.config.is_file and self.config.pace_file:
            wait_s = self._t0_s + self._played / self._file_fps - time.monotonic()
            if wait_s > 0:
                time.sleep(min(wait_s, 1.0))
                if wait_s > 1.0:
                    return None
        ok, bgr = self._capture.read()
        if not ok and self.config.is_file and self.config.loop_file and self._played > 0:
            self._capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
            self._t0_s, self._played = time.monotonic(), 0
            ok, bgr = self._capture.read()
        if not ok:
            if self.config.is_file:
                raise CameraEndOfStream(
                    f"camera {self._spec.name}: video file {self.config.device!r} ended "
                    f"after {self._played} frames (set loop_file=True to replay it)"
                )
            raise CameraFault(
                f"camera {self._spec.name}: reading {self.config.device!r} failed "
                "(unplugged, taken by another program, or the stream dropped)"
            )
        mono_s, wall_s = now_stamps()
        self._played += 1
        position_ms = float(self._capture.get(cv2.CAP_PROP_POS_MSEC))
        if bgr.ndim == 2:
            rgb = cv2.cvtColor(bgr, cv2.COLOR_GRAY2RGB)
        elif bgr.shape[2] == 4:
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGRA2RGB)
        else:
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return RawCapture(
            image=rgb,
            captured_monotonic_s=mono_s,
            captured_wall_s=wall_s,
            device_timestamp_s=position_ms / 1000.0 if position_ms > 0 else None,
        )

    def close(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def _not_found_message(self) -> str:
        device = self.config.device
        head = f"camera {self._spec.name}: OpenCV could not open {device!r}"
        if self.config.is_live_device:
            return (
                f"{head}; list devices with `ls /dev/video*` or `v4l2-ctl --list-devices`, check that "
                "this user is in the 'video' group and that no other program holds the camera"
            )
        if self.config.is_file:
            return f"{head}; the file exists but no codec in this OpenCV build can read it"
        return f"{head}; check the URL and that the stream is up"
