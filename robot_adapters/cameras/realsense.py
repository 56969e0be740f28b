"""Intel RealSense colour streams through ``pyrealsense2`` (the ``realsense`` extra; it needs
the system's ``libusb-1.0``), imported when the camera opens.

The colour stream is asked for as ``rgb8`` at the configured size and rate. Capture time is
when the frame reached this process; the device timestamp is the frame's own
(``get_timestamp()``, milliseconds in the device's time domain, usually the host-synchronised
global time). A frame that does not arrive within ``frame_timeout_s`` is a fault: the capture
thread closes the pipeline and reopens it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from robot_adapters.cameras.base import (
    CameraDependencyMissing,
    CameraFault,
    CameraNotConnected,
    CameraNotFound,
    CameraSpec,
    FrameSource,
    RawCapture,
    now_stamps,
)


@dataclass(frozen=True)
class RealSenseConfig:
    name: str = "realsense"
    serial: str | None = None  # None: the only connected device
    width_px: int = 640
    height_px: int = 480
    fps: float = 30.0  # the device supports 6, 15, 30 or 60 at most sizes
    frame_timeout_s: float = 1.0

    @property
    def spec(self) -> CameraSpec:
        return CameraSpec(self.name, self.width_px, self.height_px, self.fps)

    def __post_init__(self) -> None:
        _ = self.spec  # validates name, size and rate
        if self.serial is not None and not self.serial.strip():
            raise ValueError(f"camera {self.name}: serial is empty (use None for the only device)")
        if not 0 < self.frame_timeout_s <= 10:
            raise ValueError(f"camera {self.name}: frame_timeout_s must be in (0, 10] s")
        if float(self.fps) != int(self.fps):
            raise ValueError(f"camera {self.name}: RealSense rates are whole numbers, got {self.fps}")


def import_realsense() -> Any:
    """``pyrealsense2``, or ``CameraDependencyMissing`` saying what to install."""
    try:
        import pyrealsense2
    except ImportError as exc:  # not installed, or libusb-1.0 missing (an ImportError too)
        raise CameraDependencyMissing(
            f"RealSense cameras need pyrealsense2 ({exc}): pip install -e '.[realsense]' "
            "and, on Debian/Ubuntu, apt-get install libusb-1.0-0"
        ) from exc
    return pyrealsense2


class RealSenseFrameSource(FrameSource):
    def __init__(self, config: RealSenseConfig | None = None) -> None:
        self.config = config or RealSenseConfig()
        self._spec = self.config.spec
        self._rs: Any = None
        self._pipeline: Any = None

    @property
    def spec(self) -> CameraSpec:
        return self._spec

    def open(self) -> None:
        rs = self._rs = import_realsense()
        serials = [device.get_info(rs.camera_info.serial_number) for device in rs.context().query_devices()]
        if not serials:
            raise CameraNotFound(
                f"camera {self._spec.name}: no RealSense device found; check the USB 3 cable and "
                "`rs-enumerate-devices`"
            )
        if self.config.serial is not None and self.config.serial not in serials:
            raise CameraNotFound(
                f"camera {self._spec.name}: no RealSense with serial {self.config.serial!r}; "
                f"connected: {', '.join(serials)}"
            )
        config = rs.config()
        if self.config.serial is not None:
            config.enable_device(self.config.serial)
        config.enable_stream(
            rs.stream.color, self.config.width_px, self.config.height_px, rs.format.rgb8, int(self.config.fps)
        )
        pipeline = rs.pipeline()
        try:
            pipeline.start(config)
        except RuntimeError as exc:
            raise CameraNotFound(
                f"camera {self._spec.name}: the RealSense refused {self.config.width_px}x"
                f"{self.config.height_px} rgb8 at {self.config.fps:g} Hz ({exc}); list its modes "
                "with `rs-enumerate-devices`"
            ) from exc
        self._pipeline = pipeline

    def read(self) -> RawCapture | None:
        if self._pipeline is None:
            raise CameraNotConnected(f"camera {self._spec.name}: open() first")
        try:
            ok, frames = self._pipeline.try_wait_for_frames(int(self.config.frame_timeout_s * 1000))
        except RuntimeError as exc:
            raise CameraFault(f"camera {self._spec.name}: RealSense error: {exc}") from exc
        if not ok:
            raise CameraFault(
                f"camera {self._spec.name}: no frame in {self.config.frame_timeout_s} s "
                "(unplugged, or USB bandwidth too low: use a USB 3 port)"
            )
        mono_s, wall_s = now_stamps()
        color = frames.get_color_frame()
        if not color:
            return None
        image = np.array(np.asanyarray(color.get_data()), dtype=np.uint8, copy=True)  # (h, w, 3)
        return RawCapture(
            image=image,
            captured_monotonic_s=mono_s,
            captured_wall_s=wall_s,
            device_timestamp_s=float(color.get_timestamp()) / 1000.0,
        )

    def close(self) -> None:
        if self._pipeline is not None:
            try:
                self._pipeline.stop()
            finally:
                self._pipeline = None
