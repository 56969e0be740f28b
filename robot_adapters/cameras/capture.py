"""One capture thread per camera, keeping only the newest frame (latest-wins, like viser's
message buffer: a frame nobody took before the next one arrived is dropped and counted).

The thread owns the ``FrameSource``: it opens, reads and closes it, and crops and resizes
every image to the output resolution (``resize.fit_to_resolution``), so a consumer's
``latest()`` is a lock and a pointer copy. When the source fails the camera is reported
``FAILED`` with the reason, the source is closed and reopened with exponential backoff, and
``latest()`` keeps returning the last frame, whose age grows: the consumer decides when it is
stale (``base.is_stale``).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

from robot_adapters.cameras.base import (
    Camera,
    CameraEndOfStream,
    CameraError,
    CameraFault,
    CameraNotConnected,
    CameraSpec,
    CameraState,
    CameraStatus,
    Frame,
    FrameSource,
    Image,
    as_rgb_image,
)
from robot_adapters.cameras.resize import fit_to_resolution

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CaptureConfig:
    """Output resolution (None: the source's own) and the reconnect policy, in seconds."""

    output_width_px: int | None = None
    output_height_px: int | None = None
    reconnect_initial_s: float = 0.25
    reconnect_max_s: float = 5.0
    reconnect_factor: float = 2.0
    open_timeout_s: float = 10.0  # connect() waits this long for the first open

    def __post_init__(self) -> None:
        if (self.output_width_px is None) != (self.output_height_px is None):
            raise ValueError("give both output_width_px and output_height_px, or neither")
        if self.output_width_px is not None and min(self.output_width_px, self.output_height_px or 0) < 1:
            raise ValueError("output resolution must be positive")
        if not 0 < self.reconnect_initial_s <= self.reconnect_max_s:
            raise ValueError("need 0 < reconnect_initial_s <= reconnect_max_s")
        if self.reconnect_factor < 1:
            raise ValueError("reconnect_factor must be at least 1")
        if self.open_timeout_s <= 0:
            raise ValueError("open_timeout_s must be positive")


class ThreadedCamera(Camera):
    """A ``Camera`` over a ``FrameSource`` read by its own daemon thread."""

    def __init__(self, source: FrameSource, capture: CaptureConfig | None = None) -> None:
        self.capture = capture or CaptureConfig()
        self._source = source
        native = source.spec
        self._spec = CameraSpec(
            name=native.name,
            width=self.capture.output_width_px or native.width,
            height=self.capture.output_height_px or native.height,
            fps=native.fps,
        )
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._opened = threading.Event()  # the first open finished, successfully or not
        self._thread: threading.Thread | None = None
        self._first_open_error: BaseException | None = None
        self._state = CameraState.IDLE
        self._reason = ""
        self._latest: Frame | None = None
        self._latest_taken = True
        self._captured = 0
        self._dropped = 0
        self._errors = 0
        self._reconnects = 0

    @property
    def spec(self) -> CameraSpec:
        return self._spec

    def connect(self) -> None:
        """Start the capture thread and wait for the first open; raise its error if it failed."""
        with self._lock:
            if self._state is CameraState.CLOSED:
                raise CameraNotConnected(f"camera {self._spec.name} was closed; make a new one")
            if self._thread is not None:
                return
            self._state = CameraState.CONNECTING
            self._thread = threading.Thread(target=self._run, name=f"camera-{self._spec.name}", daemon=True)
        self._thread.start()
        if not self._opened.wait(self.capture.open_timeout_s):
            self.close()
            raise CameraFault(
                f"camera {self._spec.name}: open did not finish in {self.capture.open_timeout_s} s; "
                "check the device and raise CaptureConfig.open_timeout_s if it is slow to start"
            )
        if self._first_open_error is not None:
            error = self._first_open_error
            self.close()
            if isinstance(error, CameraError):
                raise error
            raise CameraFault(f"camera {self._spec.name}: open failed: {_describe(error)}") from error

    def latest(self) -> Frame | None:
        with self._lock:
            if self._thread is None or self._state is CameraState.CLOSED:
                raise CameraNotConnected(f"camera {self._spec.name}: call connect() first")
            self._latest_taken = True
            return self._latest

    def wait_for_frame(self, timeout_s: float, after_index: int = -1) -> Frame:
        """Block until a frame with index > ``after_index`` arrives (for checks and tests)."""
        deadline = time.monotonic() + timeout_s
        while True:
            frame = self.latest()
            if frame is not None and frame.index > after_index:
                return frame
            status = self.status()
            if status.state is CameraState.ENDED:
                raise CameraEndOfStream(f"camera {self._spec.name}: {status.reason}")
            if time.monotonic() >= deadline:
                detail = f" ({status.state.value}: {status.reason})" if status.reason else ""
                raise CameraFault(f"camera {self._spec.name}: no new frame in {timeout_s} s{detail}")
            time.sleep(min(0.005, 1.0 / self._spec.fps))

    def status(self) -> CameraStatus:
        with self._lock:
            frame = self._latest
            return CameraStatus(
                name=self._spec.name,
                state=self._state,
                reason=self._reason,
                frames_captured=self._captured,
                frames_dropped=self._dropped,
                errors=self._errors,
                reconnects=self._reconnects,
                last_frame_age_s=None if frame is None else frame.age_s(),
            )

    def close(self) -> None:
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5.0)
            if thread.is_alive():
                log.warning("camera %s: capture thread did not stop within 5 s", self._spec.name)
        with self._lock:
            self._state = CameraState.CLOSED
            if self._thread is None:
                self._thread = thread

    # ------------------------------------------------------------------ capture thread

    def _run(self) -> None:
        backoff_s = self.capture.reconnect_initial_s
        opened_before = False
        while not self._stop.is_set():
            try:
                self._source.open()
            except Exception as exc:
                if not opened_before:
                    self._set_failed(exc)
                    self._first_open_error = exc
                    self._opened.set()
                    self._safe_close()
                    return
                self._set_failed(exc)
                self._safe_close()
                self._stop.wait(backoff_s)
                backoff_s = min(backoff_s * self.capture.reconnect_factor, self.capture.reconnect_max_s)
                continue
            with self._lock:
                if opened_before:
                    self._reconnects += 1
                if self._state is not CameraState.FAILED or not opened_before:
                    self._state = CameraState.STREAMING
            opened_before = True
            self._opened.set()
            if self._read_until_failure():
                backoff_s = self.capture.reconnect_initial_s
            self._safe_close()
            with self._lock:
                if self._state is CameraState.ENDED:
                    return
            self._stop.wait(backoff_s)
            backoff_s = min(backoff_s * self.capture.reconnect_factor, self.capture.reconnect_max_s)
        self._safe_close()

    def _read_until_failure(self) -> bool:
        """Read and publish until stop or failure; True if at least one frame came."""
        got_frame = False
        while not self._stop.is_set():
            try:
                raw = self._source.read()
                if raw is None:
                    continue
                image = fit_to_resolution(
                    as_rgb_image(raw.image, self._spec.name), self._spec.width, self._spec.height
                )
            except CameraEndOfStream as exc:
                with self._lock:
                    self._state = CameraState.ENDED
                    self._reason = str(exc)
                return got_frame
            except Exception as exc:
                self._set_failed(exc)
                return got_frame
            got_frame = True
            self._publish(raw.captured_monotonic_s, raw.captured_wall_s, raw.device_timestamp_s, image)
        return got_frame

    def _publish(self, mono_s: float, wall_s: float, device_s: float | None, image: Image) -> None:
        image.flags.writeable = False  # shared by the loop, the recorder and the page
        with self._lock:
            frame = Frame(
                camera=self._spec.name,
                index=self._captured,
                image=image,
                captured_monotonic_s=mono_s,
                captured_wall_s=wall_s,
                device_timestamp_s=device_s,
            )
            if not self._latest_taken:
                self._dropped += 1
            self._latest = frame
            self._latest_taken = False
            self._captured += 1
            if self._state is CameraState.FAILED:
                self._state = CameraState.STREAMING
                self._reason = ""

    def _set_failed(self, exc: BaseException) -> None:
        reason = _describe(exc)
        log.warning("camera %s failed: %s", self._spec.name, reason)
        with self._lock:
            self._errors += 1
            self._state = CameraState.FAILED
            self._reason = reason

    def _safe_close(self) -> None:
        try:
            self._source.close()
        except Exception as exc:
            log.warning("camera %s: close failed: %s", self._spec.name, _describe(exc))


def _describe(exc: BaseException) -> str:
    return str(exc) if isinstance(exc, CameraError) else f"{type(exc).__name__}: {exc}"
