"""A station's cameras: the ``[[cameras]]`` tables of a station file, and the hub built from them.

Each table is one :class:`CameraSetup`: a name (its frames are the observation ``<name>_image``),
a backend and its few settings, the resolution the policy gets and the rate. Settings of another
backend are refused (one line naming the key), as is anything the backend's own config refuses.
Every camera gets its own capture thread, which crops and resizes to ``width_px`` x
``height_px``; MuJoCo cameras render from a copy of the simulation state on that thread
(``robot_adapters.cameras.mujoco_render``), never through robosuite's per-step rendering, so a
simulated station and a real one share one camera path. ``camera_stale_limit_s`` (a top-level
key; default three control periods) is when a frame is too old and the loop holds the robot.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final, Literal

from robot_adapters.cameras import (
    ROBOSUITE_VISIBLE_GEOM_GROUPS,
    CameraConfig,
    CaptureConfig,
    FakeCameraConfig,
    LockedMjState,
    MujocoCameraConfig,
    OpenCVConfig,
    RealSenseConfig,
    make_camera,
)
from server.station.camera_hub import CameraHub

CameraBackend = Literal["fake", "opencv", "realsense", "mujoco"]
DEVICE_DEFAULT_WIDTH_PX: Final = 640  # opencv and realsense: what is asked of the device
DEVICE_DEFAULT_HEIGHT_PX: Final = 480
# The settings that belong to one backend only.
BACKEND_OF_SETTING: Final[dict[str, tuple[str, ...]]] = {
    "device": ("opencv",),
    "fourcc": ("opencv",),
    "serial": ("realsense",),
    "mujoco_camera": ("mujoco",),
    "lag_s": ("fake",),
}


@dataclass(frozen=True)
class CameraSetup:
    """One camera of the station (a ``[[cameras]]`` table)."""

    name: str = "camera"
    """the camera's name: its frames are the observation <name>_image (letters, digits, _ or -)"""
    backend: CameraBackend = "fake"
    """fake (synthetic frames that carry their number and time), opencv (UVC webcam over V4L2, a
    video file or a stream URL), realsense (Intel RealSense colour), mujoco (a camera of the simulation)"""
    width_px: int = 128
    """width of the frames the policy gets (centre-cropped to the aspect, then resized) [px]"""
    height_px: int = 128
    """height of the frames the policy gets [px]"""
    fps: float = 30.0
    """frame rate asked of the camera [Hz]"""
    capture_width_px: int | None = None
    """resolution asked of the device or renderer [px] (default: 640x480 for opencv and realsense,
    width_px x height_px for fake and mujoco)"""
    capture_height_px: int | None = None
    """see capture_width_px [px]"""
    device: str | None = None
    """opencv: a device index ("0"), a /dev/videoN path, a video file or a stream URL"""
    fourcc: str | None = None
    """opencv: the pixel format asked of a UVC device (MJPG, YUYV; default: the driver's)"""
    serial: str | None = None
    """realsense: the device's serial number (default: the only one connected)"""
    mujoco_camera: str | None = None
    """mujoco: the camera's name in the model (agentview, robot0_eye_in_hand; default: name)"""
    lag_s: float | None = None
    """fake: delivery lag of each frame after its exposure [s]"""

    def __post_init__(self) -> None:
        for setting, backends in BACKEND_OF_SETTING.items():
            if getattr(self, setting) is not None and self.backend not in backends:
                raise ValueError(
                    f"{setting} applies to backend {' or '.join(backends)}, not {self.backend!r}"
                )
        for size in ("width_px", "height_px", "capture_width_px", "capture_height_px"):
            value = getattr(self, size)
            if value is not None and value < 1:
                raise ValueError(f"{size} must be a positive number of pixels, got {value}")
        if (self.capture_width_px is None) != (self.capture_height_px is None):
            given, missing = (
                ("capture_width_px", "capture_height_px")
                if self.capture_height_px is None
                else ("capture_height_px", "capture_width_px")
            )
            raise ValueError(f"{given} needs {missing} (give both or neither)")
        if self.backend == "opencv" and self.device is None:
            raise ValueError(
                "device is required for backend 'opencv' (an index like \"0\", /dev/video0, a file)"
            )
        self.frame_source_config()  # the backend's own checks (name, sizes, rate, fourcc, ...)
        self.capture_config()

    @property
    def capture_size_px(self) -> tuple[int, int]:
        """(width, height) asked of the device or renderer."""
        if self.capture_width_px is not None and self.capture_height_px is not None:
            return self.capture_width_px, self.capture_height_px
        if self.backend in ("opencv", "realsense"):
            return DEVICE_DEFAULT_WIDTH_PX, DEVICE_DEFAULT_HEIGHT_PX
        return self.width_px, self.height_px

    def frame_source_config(
        self, geom_groups: tuple[int, ...] = ROBOSUITE_VISIBLE_GEOM_GROUPS
    ) -> CameraConfig:
        """The backend's config; ``geom_groups``: the MuJoCo geom groups a mujoco camera shows."""
        width, height = self.capture_size_px
        match self.backend:
            case "fake":
                return FakeCameraConfig(self.name, width, height, self.fps, lag_s=self.lag_s or 0.0)
            case "opencv":
                device = self.device or "0"
                return OpenCVConfig(
                    self.name,
                    int(device) if device.isdigit() else device,
                    width,
                    height,
                    self.fps,
                    fourcc=self.fourcc,
                )
            case "realsense":
                return RealSenseConfig(self.name, self.serial, width, height, self.fps)
            case "mujoco":
                return MujocoCameraConfig(
                    self.mujoco_camera or self.name, width, height, self.fps, geom_groups, name=self.name
                )
        raise ValueError(f"unknown backend {self.backend!r}; valid: fake, opencv, realsense, mujoco")

    def capture_config(self) -> CaptureConfig:
        return CaptureConfig(output_width_px=self.width_px, output_height_px=self.height_px)


def camera_problem(
    cameras: Sequence[CameraSetup], adapter: str, adapter_image_keys: Sequence[str]
) -> tuple[str, str] | None:
    """The first cross-camera problem as (key, reason), or None: names are unique, mujoco cameras
    need the mujoco adapter, no camera's key is one the adapter renders itself."""
    seen: set[str] = set()
    for index, camera in enumerate(cameras):
        if camera.name in seen:
            return f"cameras[{index}].name", f"camera {camera.name!r} is named twice"
        seen.add(camera.name)
        if camera.backend == "mujoco" and adapter != "mujoco":
            return f"cameras[{index}].backend", f"mujoco cameras need adapter = 'mujoco', not {adapter!r}"
        if f"{camera.name}_image" in adapter_image_keys:
            return (
                f"cameras[{index}].name",
                f"{camera.name}_image is also rendered by the adapter (mujoco.cameras); "
                "render it here only (backend = 'mujoco') and drop it from mujoco.cameras",
            )
    return None


def build_camera_hub(
    cameras: Sequence[CameraSetup], stale_limit_s: float, adapter: Any = None
) -> CameraHub | None:
    """The (not yet started) hub of ``cameras``, None without cameras. MuJoCo cameras render the
    ``adapter``'s simulation (a ``MujocoAdapter``; it is connected before the hub starts)."""
    if not cameras:
        return None
    built = []
    for camera in cameras:
        state = LockedMjState.of_adapter(adapter) if camera.backend == "mujoco" else None
        built.append(make_camera(camera.frame_source_config(), camera.capture_config(), state))
    return CameraHub(built, stale_limit_s)
