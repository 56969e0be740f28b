"""Camera views for the operator page: each camera's newest frame as JPEG, on its own thread.

:class:`CameraJpegEncoder` runs one thread (``camera-jpeg``), never the control loop's: while
at least one page watches, it takes each camera's newest frame from the station's
:class:`~server.station.camera_hub.CameraHub` (a pointer copy), encodes it as JPEG if it is
new, and keeps only the latest encoding per camera (latest wins: a frame nobody sent before the
next one was encoded is dropped). With nobody watching it sleeps and encodes nothing. Pillow's
encoder releases the GIL; a 128x128 frame costs about 0.3 ms, a 640x480 one about 2 ms.

The wire format of ``/ws/cameras`` (``server.lab.api.cameras``) is defined here: a binary
message per frame, :data:`FRAME_HEADER` then the JPEG bytes, and JSON text messages for the
camera list (``hello``) and their health (``status``, :func:`camera_view_status`).
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
import math
import struct
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final, Protocol

import numpy as np
import numpy.typing as npt
from PIL import Image

from robot_adapters.cameras import CameraState, CameraStatus, Frame

log = logging.getLogger(__name__)

WIRE_VERSION: Final = 1
# version u8, camera slot u8, header bytes u16, frame index u32, message seq u32,
# age at send [ms] f32, width u16, height u16, encode time [ms] f32; little-endian; then JPEG.
FRAME_HEADER: Final = struct.Struct("<BBHIIfHHf")
MAX_CAMERAS: Final = 255  # the slot is one byte


class CameraStreamError(RuntimeError):
    """A camera stream that cannot be set up (bad configuration, too many cameras)."""


class CameraFeed(Protocol):
    """What the stream reads of the station's camera hub (``server.station.camera_hub.CameraHub``)."""

    @property
    def names(self) -> tuple[str, ...]: ...

    @property
    def stale_limit_s(self) -> float: ...

    def latest(self, name: str) -> Frame | None: ...

    def status(self, name: str) -> CameraStatus: ...


@dataclass(frozen=True)
class CameraStreamConfig:
    """Rates and sizes of the page's camera views."""

    max_fps: float = 15.0  # frames per second per camera per page, at most
    jpeg_quality: int = 80  # 1..95 (Pillow's scale)
    max_in_flight: int = 2  # frames per camera sent but not yet acknowledged by the page
    ack_timeout_s: float = 2.0  # an unacknowledged frame stops counting as in flight after this
    status_period_s: float = 0.25  # camera health messages to each page [s]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_fps) and 0 < self.max_fps <= 60):
            raise ValueError(f"max_fps must be in (0, 60], got {self.max_fps}")
        if not 1 <= self.jpeg_quality <= 95:
            raise ValueError(f"jpeg_quality must be in [1, 95], got {self.jpeg_quality}")
        if not 1 <= self.max_in_flight <= 16:
            raise ValueError(f"max_in_flight must be in [1, 16], got {self.max_in_flight}")
        if not self.ack_timeout_s > 0:
            raise ValueError(f"ack_timeout_s must be positive, got {self.ack_timeout_s}")
        if not 0.05 <= self.status_period_s <= 5:
            raise ValueError(f"status_period_s must be in [0.05, 5] s, got {self.status_period_s}")


@dataclass(frozen=True)
class EncodedFrame:
    """One camera frame as JPEG, with what the header carries."""

    camera: str
    index: int  # the camera's frame index
    jpeg: bytes
    width: int
    height: int
    captured_monotonic_s: float
    encode_ms: float


def encode_jpeg(image: npt.NDArray[np.uint8], quality: int) -> bytes:
    """An (H, W, 3) RGB uint8 image as JPEG bytes."""
    array = np.asarray(image)
    if array.dtype != np.uint8 or array.ndim != 3 or array.shape[2] != 3:
        raise CameraStreamError(f"expected an (H, W, 3) uint8 image, got {array.dtype} {array.shape}")
    buffer = io.BytesIO()
    Image.fromarray(array, mode="RGB").save(buffer, format="JPEG", quality=quality)
    return buffer.getvalue()


def pack_frame(slot: int, seq: int, frame: EncodedFrame, now_monotonic_s: float) -> bytes:
    """The binary message of one frame: header then JPEG."""
    age_ms = max(0.0, (now_monotonic_s - frame.captured_monotonic_s) * 1000.0)
    header = FRAME_HEADER.pack(
        WIRE_VERSION,
        slot,
        FRAME_HEADER.size,
        frame.index & 0xFFFFFFFF,
        seq & 0xFFFFFFFF,
        age_ms,
        min(frame.width, 0xFFFF),
        min(frame.height, 0xFFFF),
        frame.encode_ms,
    )
    return header + frame.jpeg


def unpack_frame(message: bytes) -> tuple[dict[str, Any], bytes]:
    """The header fields and the JPEG of a binary message (the page's parser, for tests)."""
    if len(message) < FRAME_HEADER.size:
        raise CameraStreamError(f"a frame message has at least {FRAME_HEADER.size} bytes, got {len(message)}")
    version, slot, header_bytes, index, seq, age_ms, width, height, encode_ms = FRAME_HEADER.unpack_from(
        message
    )
    if version != WIRE_VERSION or header_bytes < FRAME_HEADER.size:
        raise CameraStreamError(f"unknown frame header: version {version}, {header_bytes} bytes")
    fields = {
        "slot": slot,
        "index": index,
        "seq": seq,
        "age_ms": age_ms,
        "width": width,
        "height": height,
        "encode_ms": encode_ms,
    }
    return fields, message[header_bytes:]


def camera_view_status(name: str, status: CameraStatus, stale_limit_s: float) -> dict[str, Any]:
    """How the page shows a camera: ``kind`` live, stale (frames too old) or lost (not streaming).

    The same rule as the station's stale hold (``CameraHub.observation_images``): not streaming
    or no frame is lost, a newest frame older than ``stale_limit_s`` is stale.
    """
    age_s = status.last_frame_age_s
    if status.state is not CameraState.STREAMING or age_s is None:
        kind = "lost"
    elif age_s > stale_limit_s:
        kind = "stale"
    else:
        kind = "live"
    reason = status.reason or ("no frame yet" if age_s is None else "")
    return {"name": name, "kind": kind, "state": status.state.value, "reason": reason, "age_s": age_s}


class Watcher:
    """One page's subscription: an asyncio event set (thread-safely) when a new frame is encoded."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.new_frame = asyncio.Event()

    def notify(self) -> None:
        with contextlib.suppress(RuntimeError):  # the page's event loop closed: it is going away
            self.loop.call_soon_threadsafe(self.new_frame.set)


class CameraJpegEncoder:
    """The latest JPEG of every camera of ``feed``, encoded on one thread while pages watch."""

    def __init__(self, feed: CameraFeed, config: CameraStreamConfig | None = None) -> None:
        self.feed = feed
        self.config = config or CameraStreamConfig()
        self.names: tuple[str, ...] = tuple(feed.names)
        if len(self.names) > MAX_CAMERAS:
            raise CameraStreamError(f"at most {MAX_CAMERAS} cameras can be streamed, got {len(self.names)}")
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._latest: dict[str, EncodedFrame] = {}
        self._watchers: set[Watcher] = set()
        self.frames_encoded = 0
        self.encode_errors = 0
        self.encode_s_total = 0.0

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="camera-jpeg", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    # ---------------------------------------------------------------- pages

    def watch(self, loop: asyncio.AbstractEventLoop) -> Watcher:
        """Subscribe a page (the encoder runs while anyone watches); ``unwatch`` when it leaves."""
        watcher = Watcher(loop)
        with self._lock:
            self._watchers.add(watcher)
        self._wake.set()
        return watcher

    def unwatch(self, watcher: Watcher) -> None:
        with self._lock:
            self._watchers.discard(watcher)

    @property
    def n_watchers(self) -> int:
        with self._lock:
            return len(self._watchers)

    def latest(self, name: str) -> EncodedFrame | None:
        with self._lock:
            return self._latest.get(name)

    def statuses(self) -> list[dict[str, Any]]:
        """:func:`camera_view_status` of every camera, in slot order."""
        limit_s = self.feed.stale_limit_s
        return [camera_view_status(name, self.feed.status(name), limit_s) for name in self.names]

    # ---------------------------------------------------------------- the encoder thread

    def _run(self) -> None:
        period_s = 1.0 / self.config.max_fps
        while not self._stop.is_set():
            if self.n_watchers == 0:
                self._wake.wait(0.5)
                self._wake.clear()
                continue
            started_s = time.monotonic()
            if self._encode_new_frames(self.names):
                with self._lock:
                    watchers = list(self._watchers)
                for watcher in watchers:
                    watcher.notify()
            self._stop.wait(max(0.0, started_s + period_s - time.monotonic()))

    def _encode_new_frames(self, names: Sequence[str]) -> bool:
        """Encode each camera's newest frame if it is new; True if any was."""
        encoded_any = False
        for name in names:
            frame = self.feed.latest(name)
            previous = self.latest(name)
            if frame is None or (previous is not None and previous.index == frame.index):
                continue
            t0 = time.perf_counter()
            try:
                jpeg = encode_jpeg(frame.image, self.config.jpeg_quality)
            except Exception as exc:  # one bad frame must not end the views
                self.encode_errors += 1
                log.warning("camera %s: frame %d not encoded: %s", name, frame.index, exc)
                continue
            encode_s = time.perf_counter() - t0
            height, width = frame.image.shape[:2]
            encoded = EncodedFrame(
                name, frame.index, jpeg, width, height, frame.captured_monotonic_s, encode_s * 1000.0
            )
            with self._lock:
                self._latest[name] = encoded
            self.frames_encoded += 1
            self.encode_s_total += encode_s
            encoded_any = True
        return encoded_any
