"""The data of the 3D view: its configuration and one frame (robot state and overlays), validated."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from server.core.protocol import StateSnapshot

FloatArray = npt.NDArray[np.float64]


class SceneViewError(RuntimeError):
    """A scene view that cannot start or was given malformed data."""


@dataclass(frozen=True)
class SceneViewConfig:
    """Where the viser server listens and how often it is refreshed."""

    host: str = "127.0.0.1"
    port: int = 8081  # 0: pick a free port
    rate_hz: float = 30.0  # at most this many frames per second reach the browsers
    arrow_length_m: float = 0.2  # length of a full-scale (norm 1) direction arrow
    path_thickness_m: float = 0.006
    camera_position_m: tuple[float, float, float] = (1.0, 0.0, 1.5)
    camera_look_at_m: tuple[float, float, float] = (-0.3, 0.0, 0.95)

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be in [0, 65535], got {self.port}")
        if not 0 < self.rate_hz <= 60:
            raise ValueError(f"rate_hz must be in (0, 60], got {self.rate_hz}")
        if self.arrow_length_m <= 0 or self.path_thickness_m <= 0:
            raise ValueError("arrow_length_m and path_thickness_m must be positive")


@dataclass(frozen=True)
class SceneFrame:
    """One frame of the view. Arrays are copies owned by the frame."""

    qpos: FloatArray  # (nq,); (0,) for a view without a MuJoCo model
    mocap_pos: FloatArray | None = None  # (nmocap, 3)
    mocap_quat: FloatArray | None = None  # (nmocap, 4) wxyz
    ee_position: FloatArray | None = None  # (3,) metres, world frame
    ee_quat_xyzw: FloatArray | None = None  # (4,) the tool's orientation, world frame
    planned_path: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))  # (k, 3) metres
    human_dir: FloatArray = field(default_factory=lambda: np.zeros(3))  # (3,) normalised
    executed_dir: FloatArray = field(default_factory=lambda: np.zeros(3))  # (3,) normalised
    alpha: FloatArray = field(default_factory=lambda: np.ones(1))  # (n_groups,)
    images: dict[str, npt.NDArray[np.uint8]] = field(default_factory=dict)  # camera -> (H, W, 3)

    def __post_init__(self) -> None:
        if self.qpos.ndim != 1:
            raise SceneViewError(f"qpos must be (nq,), got shape {self.qpos.shape}")
        if self.planned_path.ndim != 2 or self.planned_path.shape[1] != 3:
            raise SceneViewError(f"planned_path must be (k, 3), got {self.planned_path.shape}")
        for name in ("human_dir", "executed_dir"):
            if getattr(self, name).shape != (3,):
                raise SceneViewError(f"{name} must be (3,), got {getattr(self, name).shape}")
        if self.ee_position is not None and self.ee_position.shape != (3,):
            raise SceneViewError(f"ee_position must be (3,), got {self.ee_position.shape}")
        if self.ee_quat_xyzw is not None and (
            self.ee_quat_xyzw.shape != (4,) or not np.linalg.norm(self.ee_quat_xyzw) > 0.5
        ):
            raise SceneViewError(f"ee_quat_xyzw must be a unit (4,) quaternion, got {self.ee_quat_xyzw}")


def frame_from_snapshot(
    qpos: npt.ArrayLike,
    snapshot: StateSnapshot | None,
    mocap_pos: npt.ArrayLike | None = None,
    mocap_quat: npt.ArrayLike | None = None,
) -> SceneFrame:
    """A frame from the simulator state and the station's latest snapshot."""
    kwargs: dict[str, Any] = {}
    if snapshot is not None:
        if len(snapshot.ee_position) == 3:
            kwargs["ee_position"] = np.array(snapshot.ee_position, dtype=np.float64)
        if snapshot.planned_path:
            kwargs["planned_path"] = np.array(snapshot.planned_path, dtype=np.float64).reshape(-1, 3)
        if len(snapshot.human_command) >= 3:
            kwargs["human_dir"] = np.array(snapshot.human_command[:3], dtype=np.float64)
        if len(snapshot.executed_command) >= 3:
            kwargs["executed_dir"] = np.array(snapshot.executed_command[:3], dtype=np.float64)
        if snapshot.alpha:
            kwargs["alpha"] = np.array(snapshot.alpha, dtype=np.float64)
    return SceneFrame(
        qpos=np.array(qpos, dtype=np.float64).ravel(),
        mocap_pos=None if mocap_pos is None else np.array(mocap_pos, dtype=np.float64),
        mocap_quat=None if mocap_quat is None else np.array(mocap_quat, dtype=np.float64),
        **kwargs,
    )
