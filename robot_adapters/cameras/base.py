"""The camera interface: a spec, a frame, the consumer role (``Camera``) and the device role
(``FrameSource``), one exception tree.

Images are RGB ``uint8`` arrays of shape (H, W, 3), row 0 at the top. Times are seconds: the
capture time of a frame on ``time.monotonic()`` (what ages and staleness are computed from)
and on the wall clock (``time.time()``, for the episode file), plus the device's own
timestamp when it has one (media time of a video file, V4L2 buffer time, RealSense sensor
time, MuJoCo simulation time). Constructors store configuration; I/O starts in ``connect()``
(``Camera``) or ``open()`` (``FrameSource``, called on the capture thread).
"""

from __future__ import annotations

import abc
import enum
import time
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Final, Self

import numpy as np
import numpy.typing as npt

Image = npt.NDArray[np.uint8]  # (H, W, 3) RGB
CHANNELS: Final = 3
DEFAULT_STALE_PERIODS: Final = 3  # a frame older than 3 control periods is stale (station default)


class CameraError(RuntimeError):
    """Base of camera errors."""


class CameraNotConnected(CameraError):
    """A call that needs ``connect()`` first (or was made after ``close()``)."""


class CameraNotFound(CameraError):
    """The device, file or camera name does not exist or cannot be opened."""


class CameraDependencyMissing(CameraError):
    """An optional package a backend needs is not installed."""


class CameraFault(CameraError):
    """The camera stopped delivering frames (unplugged, driver error, bad frame)."""


class CameraEndOfStream(CameraFault):
    """A finite source (a video file) has no more frames; it is not reconnected."""


@dataclass(frozen=True)
class CameraSpec:
    """What a camera delivers: name, resolution in pixels, nominal rate in Hz, channels."""

    name: str
    width: int
    height: int
    fps: float
    channels: int = CHANNELS

    def __post_init__(self) -> None:
        if not self.name or not self.name.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"camera name {self.name!r} must be non-empty letters, digits, '_' or '-'")
        if self.width < 1 or self.height < 1:
            raise ValueError(
                f"camera {self.name}: resolution must be positive, got {self.width}x{self.height}"
            )
        if not np.isfinite(self.fps) or self.fps <= 0:
            raise ValueError(f"camera {self.name}: fps must be positive, got {self.fps}")
        if self.channels != CHANNELS:
            raise ValueError(f"camera {self.name}: only RGB (3 channels) is supported, got {self.channels}")


@dataclass(frozen=True)
class RawCapture:
    """One image as a ``FrameSource`` read it, before resizing."""

    image: Image  # (h, w, 3) RGB uint8, any size
    captured_monotonic_s: float
    captured_wall_s: float
    device_timestamp_s: float | None = None


@dataclass(frozen=True, eq=False)
class Frame:
    """One delivered frame: the image at the camera's output resolution and when it was taken."""

    camera: str
    index: int  # 0, 1, 2, ... per camera, over reconnects
    image: Image  # (H, W, 3) RGB uint8, H x W = the camera's spec
    captured_monotonic_s: float
    captured_wall_s: float
    device_timestamp_s: float | None = None

    def age_s(self, now_monotonic_s: float | None = None) -> float:
        """Seconds since capture on the monotonic clock (``now`` defaults to the present)."""
        now = time.monotonic() if now_monotonic_s is None else now_monotonic_s
        return now - self.captured_monotonic_s


def stale_limit_s(control_period_s: float, periods: int = DEFAULT_STALE_PERIODS) -> float:
    """The default staleness limit in seconds: ``periods`` control periods."""
    if control_period_s <= 0 or periods < 1:
        raise ValueError("control_period_s must be positive and periods at least 1")
    return control_period_s * periods


def is_stale(frame: Frame | None, limit_s: float, now_monotonic_s: float | None = None) -> bool:
    """True when there is no frame or it is older than ``limit_s`` seconds."""
    if not limit_s > 0:
        raise ValueError(f"staleness limit must be positive seconds, got {limit_s}")
    return frame is None or frame.age_s(now_monotonic_s) > limit_s


def now_stamps() -> tuple[float, float]:
    """(monotonic, wall) seconds, taken together."""
    return time.monotonic(), time.time()


def as_rgb_image(image: Any, source: str) -> Image:
    """Check that ``image`` is an (h, w, 3) uint8 array; raise ``CameraFault`` otherwise."""
    array = np.asarray(image)
    if array.dtype != np.uint8 or array.ndim != 3 or array.shape[2] != CHANNELS or 0 in array.shape:
        raise CameraFault(
            f"camera {source}: expected an (h, w, 3) uint8 image, got {array.dtype} {array.shape}"
        )
    return array


class CameraState(enum.Enum):
    IDLE = "idle"  # constructed, connect() not called
    CONNECTING = "connecting"
    STREAMING = "streaming"
    FAILED = "failed"  # the last open or read failed; reconnects are being tried
    ENDED = "ended"  # a finite source ran out of frames
    CLOSED = "closed"


@dataclass(frozen=True)
class CameraStatus:
    """A camera's health at one instant."""

    name: str
    state: CameraState
    reason: str  # why it is failed or ended; "" otherwise
    frames_captured: int
    frames_dropped: int  # frames replaced by a newer one before anyone took them
    errors: int  # failed opens and reads
    reconnects: int  # successful opens after the first
    last_frame_age_s: float | None  # None: no frame yet


class Camera(abc.ABC):
    """connect / latest / status / close. ``latest()`` never blocks and never does I/O."""

    @property
    @abc.abstractmethod
    def spec(self) -> CameraSpec: ...

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the device and start capturing; raise ``CameraError`` if it cannot be opened."""

    @abc.abstractmethod
    def latest(self) -> Frame | None:
        """The newest frame (None before the first); its age keeps growing if the camera stalls."""

    @abc.abstractmethod
    def status(self) -> CameraStatus: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class FrameSource(abc.ABC):
    """The device role: blocking reads, called only from one capture thread.

    ``read()`` returns within about a second: a ``RawCapture``, or None when no new image came
    (the caller checks for shutdown and calls again). It raises ``CameraFault`` when the device
    failed (the capture thread closes and reopens it) and ``CameraEndOfStream`` at the end of a
    finite source.
    """

    @property
    @abc.abstractmethod
    def spec(self) -> CameraSpec:
        """The native (requested) resolution and rate, known without I/O."""

    @abc.abstractmethod
    def open(self) -> None: ...

    @abc.abstractmethod
    def read(self) -> RawCapture | None: ...

    @abc.abstractmethod
    def close(self) -> None:
        """Release the device; safe to call when not open."""
