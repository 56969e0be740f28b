"""Cameras: one consumer interface (``Camera``), one device interface (``FrameSource``), one
file per backend (OpenCV/V4L2, RealSense, MuJoCo rendering, fake) and one capture thread
per camera that keeps the newest frame (``ThreadedCamera``).

Importing this package imports neither OpenCV, MuJoCo nor pyrealsense2; opening a camera
that needs one does.
"""

from robot_adapters.cameras.base import (
    DEFAULT_STALE_PERIODS,
    Camera,
    CameraDependencyMissing,
    CameraEndOfStream,
    CameraError,
    CameraFault,
    CameraNotConnected,
    CameraNotFound,
    CameraSpec,
    CameraState,
    CameraStatus,
    Frame,
    FrameSource,
    RawCapture,
    is_stale,
    stale_limit_s,
)
from robot_adapters.cameras.capture import CaptureConfig, ThreadedCamera
from robot_adapters.cameras.factory import CameraConfig, make_camera, make_frame_source
from robot_adapters.cameras.fake import FakeCameraConfig, FakeFrameSource
from robot_adapters.cameras.mujoco_render import (
    ROBOSUITE_VISIBLE_GEOM_GROUPS,
    LockedMjState,
    MjStateSnapshot,
    MjStateSource,
    MujocoCameraConfig,
    MujocoFrameSource,
    PublishedMjState,
)
from robot_adapters.cameras.opencv import OpenCVConfig, OpenCVFrameSource
from robot_adapters.cameras.pixel_stamp import PixelStamp, StampUnreadable, draw_stamp, read_stamp
from robot_adapters.cameras.realsense import RealSenseConfig, RealSenseFrameSource
from robot_adapters.cameras.resize import center_crop_to_aspect, fit_to_resolution

__all__ = [
    "DEFAULT_STALE_PERIODS",
    "ROBOSUITE_VISIBLE_GEOM_GROUPS",
    "Camera",
    "CameraConfig",
    "CameraDependencyMissing",
    "CameraEndOfStream",
    "CameraError",
    "CameraFault",
    "CameraNotConnected",
    "CameraNotFound",
    "CameraSpec",
    "CameraState",
    "CameraStatus",
    "CaptureConfig",
    "FakeCameraConfig",
    "FakeFrameSource",
    "Frame",
    "FrameSource",
    "LockedMjState",
    "MjStateSnapshot",
    "MjStateSource",
    "MujocoCameraConfig",
    "MujocoFrameSource",
    "OpenCVConfig",
    "OpenCVFrameSource",
    "PixelStamp",
    "PublishedMjState",
    "RawCapture",
    "RealSenseConfig",
    "RealSenseFrameSource",
    "StampUnreadable",
    "ThreadedCamera",
    "center_crop_to_aspect",
    "draw_stamp",
    "fit_to_resolution",
    "is_stale",
    "make_camera",
    "make_frame_source",
    "read_stamp",
    "stale_limit_s",
]
