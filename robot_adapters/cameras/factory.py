"""Build a camera from its configuration (the station file's composition root calls this)."""

from __future__ import annotations

from robot_adapters.cameras.base import FrameSource
from robot_adapters.cameras.capture import CaptureConfig, ThreadedCamera
from robot_adapters.cameras.fake import FakeCameraConfig, FakeFrameSource
from robot_adapters.cameras.mujoco_render import MjStateSource, MujocoCameraConfig, MujocoFrameSource
from robot_adapters.cameras.opencv import OpenCVConfig, OpenCVFrameSource
from robot_adapters.cameras.realsense import RealSenseConfig, RealSenseFrameSource

CameraConfig = OpenCVConfig | RealSenseConfig | MujocoCameraConfig | FakeCameraConfig


def make_frame_source(config: CameraConfig, mujoco_state: MjStateSource | None = None) -> FrameSource:
    """The backend for ``config``; MuJoCo cameras need the simulation's ``mujoco_state``."""
    match config:
        case OpenCVConfig():
            return OpenCVFrameSource(config)
        case RealSenseConfig():
            return RealSenseFrameSource(config)
        case MujocoCameraConfig():
            if mujoco_state is None:
                raise ValueError(
                    f"MuJoCo camera {config.camera!r} needs mujoco_state (LockedMjState.of_adapter(adapter))"
                )
            return MujocoFrameSource(config, mujoco_state)
        case FakeCameraConfig():
            return FakeFrameSource(config)
    raise ValueError(
        f"unknown camera config {type(config).__name__}; "
        "valid: OpenCVConfig, RealSenseConfig, MujocoCameraConfig, FakeCameraConfig"
    )


def make_camera(
    config: CameraConfig,
    capture: CaptureConfig | None = None,
    mujoco_state: MjStateSource | None = None,
) -> ThreadedCamera:
    """A ``ThreadedCamera`` (not yet connected) over the backend for ``config``."""
    return ThreadedCamera(make_frame_source(config, mujoco_state), capture)
