"""The station's cameras: started before the control loop, read by it each tick, closed after it.

A :class:`CameraHub` holds the station's :class:`~robot_adapters.cameras.Camera`\\ s (one capture
thread each, frames already cropped and resized to the policy's resolution off the loop's
thread). The loop calls :meth:`CameraHub.observation_images` once per tick: the newest frame of
every camera under its observation key (``<name>_image``, the key the MuJoCo adapter, the
dataset and the policy use), each frame's age, and the cameras that are stale. A camera is stale
when its newest frame is older than ``stale_limit_s``, when it has no frame, or when it is not
streaming (failed, ended, closed); the loop then holds the robot. Reconnecting is the capture
thread's job: once fresh frames come again the camera is no longer stale.

Everything here is a lock and a pointer copy per camera (no I/O, no image copies): the loop,
the recorder and the operator page share the frames, which are read-only arrays. The page reads
:attr:`names`, :meth:`latest`, :meth:`status` and :attr:`stale_limit_s`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Final, NamedTuple

import numpy as np
import numpy.typing as npt

from robot_adapters.cameras import (
    Camera,
    CameraError,
    CameraNotConnected,
    CameraState,
    CameraStatus,
    Frame,
)

log = logging.getLogger(__name__)

IMAGE_KEY_SUFFIX: Final = "_image"
NO_FRAME_INDEX: Final = -1  # a camera without any frame yet
Image = npt.NDArray[np.uint8]  # (H, W, 3) RGB


def image_key(camera: str) -> str:
    """The observation key of ``camera``'s frames: ``<camera>_image``."""
    return f"{camera}{IMAGE_KEY_SUFFIX}"


class CameraHubError(RuntimeError):
    """The station's cameras cannot be used (a duplicate name, a camera that does not open)."""


class CameraObservation(NamedTuple):
    """The cameras' part of one tick's observation."""

    images: dict[str, Image]  # observation key (<name>_image) -> (H, W, 3) uint8, read-only
    ages_s: dict[str, float]  # camera name -> age of its frame [s] (-1.0: no frame)
    stale: list[str]  # names of the stale cameras, in the hub's order ([] when all are fresh)
    frame_index: dict[str, int]  # camera name -> the frame's index (NO_FRAME_INDEX: none)
    reason: str  # why the stale cameras are stale, one line ("" when none is)


class CameraHub:
    """A station's cameras: ``start``/``close``, the loop's ``observation_images``, the page's reads."""

    def __init__(
        self,
        cameras: Sequence[Camera],
        stale_limit_s: float,
        first_frame_timeout_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (np.isfinite(stale_limit_s) and stale_limit_s > 0):
            raise ValueError(f"stale_limit_s must be positive seconds, got {stale_limit_s}")
        if not first_frame_timeout_s > 0:
            raise ValueError(f"first_frame_timeout_s must be positive, got {first_frame_timeout_s}")
        names = [c.spec.name for c in cameras]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise CameraHubError(f"camera names must be unique; repeated: {', '.join(duplicates)}")
        self.cameras: tuple[Camera, ...] = tuple(cameras)
        self._by_name = {c.spec.name: c for c in self.cameras}
        self._stale_limit_s = float(stale_limit_s)
        self.first_frame_timeout_s = first_frame_timeout_s
        self._clock = clock  # the cameras' clock: time.monotonic (frames are stamped on it)
        self._started = False

    # ---------------------------------------------------------------- what it holds

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    @property
    def stale_limit_s(self) -> float:
        """A frame older than this is stale: the loop holds the robot [s]."""
        return self._stale_limit_s

    @property
    def observation_shapes(self) -> dict[str, tuple[int, int, int]]:
        """Observation key -> (H, W, 3) of each camera's frames."""
        return {image_key(c.spec.name): (c.spec.height, c.spec.width, c.spec.channels) for c in self.cameras}

    def __len__(self) -> int:
        return len(self.cameras)

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        """Connect every camera and wait for its first frame; on any failure close them all."""
        if self._started:
            return
        try:
            for camera in self.cameras:
                camera.connect()
            deadline = self._clock() + self.first_frame_timeout_s
            for camera in self.cameras:
                self._wait_first_frame(camera, deadline)
        except CameraError as exc:
            self._close_all()
            raise CameraHubError(f"the station's cameras cannot start: {exc}") from exc
        except BaseException:
            self._close_all()
            raise
        self._started = True

    def close(self) -> None:
        self._started = False
        self._close_all()

    def __enter__(self) -> CameraHub:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- reads, any thread

    def latest(self, name: str) -> Frame | None:
        """The newest frame of camera ``name`` (None before the first or when not started)."""
        camera = self._camera(name)
        try:
            return camera.latest()
        except CameraNotConnected:
            return None

    def status(self, name: str) -> CameraStatus:
        return self._camera(name).status()

    def observation_images(self, now_s: float | None = None) -> CameraObservation:
        """Every camera's newest frame for one tick; ``now_s`` on ``time.monotonic`` (default: now)."""
        now = self._clock() if now_s is None else now_s
        images: dict[str, Image] = {}
        ages: dict[str, float] = {}
        index: dict[str, int] = {}
        stale: list[str] = []
        reasons: list[str] = []
        for camera in self.cameras:
            spec = camera.spec
            frame = self.latest(spec.name)
            status = camera.status()
            if frame is None:
                images[image_key(spec.name)] = _black(spec.height, spec.width)
                ages[spec.name] = -1.0
                index[spec.name] = NO_FRAME_INDEX
            else:
                images[image_key(spec.name)] = frame.image
                ages[spec.name] = max(0.0, frame.age_s(now))
                index[spec.name] = frame.index
            why = _why_stale(spec.name, status, frame, ages[spec.name], self._stale_limit_s)
            if why:
                stale.append(spec.name)
                reasons.append(f"camera {spec.name} {why}")
        return CameraObservation(images, ages, stale, index, "; ".join(reasons))

    # ---------------------------------------------------------------- internals

    def _camera(self, name: str) -> Camera:
        try:
            return self._by_name[name]
        except KeyError:
            valid = ", ".join(self._by_name) or "none"
            raise KeyError(f"no camera {name!r}; cameras: {valid}") from None

    def _wait_first_frame(self, camera: Camera, deadline_s: float) -> None:
        while camera.latest() is None:
            status = camera.status()
            if status.state in (CameraState.FAILED, CameraState.ENDED, CameraState.CLOSED):
                raise CameraHubError(
                    f"camera {camera.spec.name} gave no first frame: {status.state.value} ({status.reason})"
                )
            if self._clock() > deadline_s:
                raise CameraHubError(
                    f"camera {camera.spec.name} gave no frame within {self.first_frame_timeout_s:.1f} s "
                    "of starting; check the device (blendagger stations check FILE)"
                )
            time.sleep(0.005)

    def _close_all(self) -> None:
        for camera in self.cameras:
            try:
                camera.close()
            except Exception as exc:  # closing the others matters more
                log.warning("camera %s: close failed: %s", camera.spec.name, exc)


def _why_stale(name: str, status: CameraStatus, frame: Frame | None, age_s: float, limit_s: float) -> str:
    """Why camera ``name`` is stale ("" when it is fresh)."""
    if status.state is not CameraState.STREAMING:
        reason = status.reason.removeprefix(f"camera {name}: ")
        detail = f": {reason}" if reason else ""
        return f"is {status.state.value}{detail}"
    if frame is None:
        return "has no frame yet"
    if age_s > limit_s:
        return f"is stale: its newest frame is {age_s * 1000:.0f} ms old (limit {limit_s * 1000:.0f} ms)"
    return ""


def _black(height: int, width: int) -> Image:
    image = np.zeros((height, width, 3), dtype=np.uint8)
    image.flags.writeable = False
    return image
