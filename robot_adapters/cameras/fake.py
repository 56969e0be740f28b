"""A fake camera: synthetic frames on a real schedule, with faults on command.

Frame ``n`` is exposed at ``t0 + n / fps`` (``t0``: the open time on ``time.monotonic()``) and
carries ``n`` and that exposure time in its pixels (``pixel_stamp``), so a test can follow
any frame through the capture thread, a recorder or a browser and check its order and age.
The bottom half shows a moving square over a gradient. Faults, thread-safe, from any thread:
``pause()`` (no frames until ``resume()``, the last one goes stale), ``fail(reason)`` (reads and
opens raise ``CameraFault`` until ``recover()``) and ``set_lag(seconds)`` (each frame is
delivered that long after its exposure).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from robot_adapters.cameras.base import (
    CameraFault,
    CameraNotConnected,
    CameraSpec,
    FrameSource,
    Image,
    RawCapture,
)
from robot_adapters.cameras.pixel_stamp import MIN_HEIGHT_PX, MIN_WIDTH_PX, draw_stamp

_POLL_S = 0.1  # read() returns None after this long without a frame


@dataclass(frozen=True)
class FakeCameraConfig:
    name: str = "fake"
    width_px: int = 320
    height_px: int = 240
    fps: float = 30.0
    lag_s: float = 0.0  # initial delivery lag after exposure

    @property
    def spec(self) -> CameraSpec:
        return CameraSpec(self.name, self.width_px, self.height_px, self.fps)

    def __post_init__(self) -> None:
        _ = self.spec  # validates name, size and rate
        if self.width_px < MIN_WIDTH_PX or self.height_px < MIN_HEIGHT_PX:
            raise ValueError(f"fake camera frames need at least {MIN_WIDTH_PX}x{MIN_HEIGHT_PX} px")
        if not 0 <= self.lag_s < 60:
            raise ValueError("lag_s must be in [0, 60) s")


class FakeFrameSource(FrameSource):
    """Deterministic stamped frames at ``fps``; see the module docstring for the fault controls."""

    def __init__(self, config: FakeCameraConfig | None = None) -> None:
        self.config = config or FakeCameraConfig()
        self._spec = self.config.spec
        self._control = threading.Lock()
        self._paused = False
        self._failure: str | None = None
        self._lag_s = self.config.lag_s
        self._open = False
        self._t0_monotonic_s = 0.0
        self._t0_wall_s = 0.0
        self._next_number = 0
        self._background: Image | None = None
        self.opens = 0  # successful open() calls
        self.delivered = 0  # frames returned by read()

    @property
    def spec(self) -> CameraSpec:
        return self._spec

    # ------------------------------------------------------------------ fault controls

    def pause(self) -> None:
        with self._control:
            self._paused = True

    def resume(self) -> None:
        with self._control:
            self._paused = False

    def fail(self, reason: str = "fake camera unplugged") -> None:
        with self._control:
            self._failure = reason

    def recover(self) -> None:
        with self._control:
            self._failure = None

    def set_lag(self, lag_s: float) -> None:
        if not 0 <= lag_s < 60:
            raise ValueError("lag_s must be in [0, 60) s")
        with self._control:
            self._lag_s = lag_s

    # ------------------------------------------------------------------ FrameSource

    def open(self) -> None:
        with self._control:
            if self._failure is not None:
                raise CameraFault(f"camera {self._spec.name}: {self._failure}")
        height, width = self.config.height_px, self.config.width_px
        rows = np.linspace(40, 200, height, dtype=np.float32)[:, None]
        cols = np.linspace(0, 80, width, dtype=np.float32)[None, :]
        background = np.empty((height, width, 3), dtype=np.uint8)
        background[..., 0] = (rows + cols).astype(np.uint8)
        background[..., 1] = (rows * 0.8).astype(np.uint8)
        background[..., 2] = (220 - cols).astype(np.uint8)
        self._background = background
        if self.opens == 0:  # the schedule (and frame numbers) continue over reopens
            self._t0_monotonic_s, self._t0_wall_s = time.monotonic(), time.time()
        self._open = True
        self.opens += 1

    def read(self) -> RawCapture | None:
        if not self._open:
            raise CameraNotConnected(f"camera {self._spec.name}: open() first")
        give_up = time.monotonic() + _POLL_S
        while True:
            with self._control:
                failure, paused, lag_s = self._failure, self._paused, self._lag_s
            if failure is not None:
                raise CameraFault(f"camera {self._spec.name}: {failure}")
            now = time.monotonic()
            newest = math.floor((now - lag_s - self._t0_monotonic_s) * self._spec.fps)
            number = max(self._next_number, newest)
            ready_at = self._t0_monotonic_s + number / self._spec.fps + lag_s
            if paused:
                self._next_number = max(self._next_number, newest + 1)  # exposures while paused are lost
            elif ready_at <= now:
                break
            if now >= give_up:
                return None
            wake_at = give_up if paused else min(give_up, ready_at)
            time.sleep(max(0.001, wake_at - now))
        self._next_number = number + 1
        exposure_s = self._t0_monotonic_s + number / self._spec.fps
        self.delivered += 1
        return RawCapture(
            image=self.image(number, exposure_s),
            captured_monotonic_s=exposure_s,
            captured_wall_s=self._t0_wall_s + (exposure_s - self._t0_monotonic_s),
            device_timestamp_s=number / self._spec.fps,
        )

    def close(self) -> None:
        self._open = False

    def image(self, number: int, exposure_s: float) -> Image:
        """Frame ``number``: the gradient, a square moving with ``number``, the stamp on top."""
        if self._background is None:
            raise CameraNotConnected(f"camera {self._spec.name}: open() first")
        image = self._background.copy()
        height, width = image.shape[:2]
        side = max(4, height // 6)
        x = int((number * 3) % max(1, width - side))
        y = height // 2 + (height // 2 - side) // 2
        image[y : y + side, x : x + side] = (230, 60, 40)
        draw_stamp(image, number, exposure_s)
        return image
