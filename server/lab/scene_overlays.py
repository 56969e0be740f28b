"""What the 3D view draws on top of the robot: the planned path, the commands, the tool frame, the fence.

Pure drawing on a viser scene (``server.scene``), called on the view's render thread inside
``server.atomic()``. Colours run from the operator's orange (alpha 0) to the policy's blue
(alpha 1). :class:`SceneDecor` says what a view draws besides a frame's overlays: the arm's
fence box, the tool frame, and a note for the operator (what is and is not drawn).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from server.lab.scene_frame import SceneFrame, SceneViewConfig

POLICY_RGB = np.array([31.0, 119.0, 180.0])  # alpha = 1
HUMAN_RGB = np.array([255.0, 127.0, 14.0])  # alpha = 0
FENCE_RGB = (200, 40, 40)
FENCE_THICKNESS_M = 0.004
BOX_EDGES = ((0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7))


@dataclass(frozen=True)
class SceneDecor:
    """Drawn once per view besides each frame's overlays. Box corners in metres, base frame."""

    tool_frame: bool = False  # axes at the end effector from the frame's ee pose
    floor_grid: bool = False  # a floor grid and the base frame (for a view without a model)
    fence_min_m: tuple[float, float, float] | None = None
    fence_max_m: tuple[float, float, float] | None = None
    note: str = ""  # markdown shown in the view's panel (e.g. "no arm model: tool frame only")
    tool_axes_length_m: float = 0.08

    def __post_init__(self) -> None:
        if (self.fence_min_m is None) != (self.fence_max_m is None):
            raise ValueError("give both fence_min_m and fence_max_m, or neither")
        if self.fence_min_m is not None and self.fence_max_m is not None:
            lo, hi = np.asarray(self.fence_min_m), np.asarray(self.fence_max_m)
            if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite([lo, hi])) or np.any(lo >= hi):
                raise ValueError(f"fence must be two finite (3,) corners with min < max, got {lo}, {hi}")
        if not self.tool_axes_length_m > 0:
            raise ValueError("tool_axes_length_m must be positive")


def alpha_rgb(alpha: float) -> tuple[int, int, int]:
    """Colour of a given alpha: policy blue at 1, operator orange at 0."""
    a = min(1.0, max(0.0, alpha)) if math.isfinite(alpha) else 1.0
    rgb = a * POLICY_RGB + (1.0 - a) * HUMAN_RGB
    r, g, b = (int(v) for v in np.rint(rgb))
    return (r, g, b)


def box_segments(lo: npt.ArrayLike, hi: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The 12 edges of the axis-aligned box ``lo``..``hi``: (12, 2, 3) metres."""
    lo_, hi_ = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    corners = np.array([[(hi_ if (i >> k) & 1 else lo_)[k] for k in range(3)] for i in range(8)])  # (8, 3)
    return np.stack([np.stack([corners[a], corners[b]]) for a, b in BOX_EDGES])


def draw_decor(server: Any, decor: SceneDecor) -> None:
    """The static parts: the fence box, the base frame and the note (once, at start)."""
    scene = server.scene
    if decor.fence_min_m is not None and decor.fence_max_m is not None:
        edges = box_segments(decor.fence_min_m, decor.fence_max_m)  # (12, 2, 3)
        scene.add_line_segments("/decor/fence", edges, colors=FENCE_RGB, thickness=FENCE_THICKNESS_M)
    if decor.floor_grid:
        scene.add_frame("/decor/base", axes_length=0.15, axes_radius=0.006)
        scene.add_grid("/decor/floor", width=1.5, height=1.5, cell_size=0.1)
    if decor.note:
        server.gui.add_markdown(decor.note)


def draw_frame_overlays(scene: Any, frame: SceneFrame, config: SceneViewConfig, decor: SceneDecor) -> None:
    """The planned path, the human and executed direction arrows, and the tool frame."""
    translation_alpha = float(np.min(frame.alpha[: min(2, frame.alpha.size)]))
    path = frame.planned_path
    if path.shape[0] >= 2:
        segments = np.stack([path[:-1], path[1:]], axis=1)  # (k-1, 2, 3)
        scene.add_line_segments(
            "/overlay/planned_path", segments, colors=alpha_rgb(1.0), thickness=config.path_thickness_m
        )
    else:
        scene.add_line_segments("/overlay/planned_path", np.zeros((1, 2, 3)), colors=(0, 0, 0), visible=False)
    origin = frame.ee_position if frame.ee_position is not None else (path[0] if len(path) else None)
    for name, direction, rgb in (
        ("human", frame.human_dir, tuple(int(c) for c in HUMAN_RGB)),
        ("executed", frame.executed_dir, alpha_rgb(translation_alpha)),
    ):
        visible = origin is not None and float(np.linalg.norm(direction)) > 1e-3
        start = np.zeros(3) if origin is None else origin
        points = np.stack([start, start + config.arrow_length_m * direction])[None]  # (1, 2, 3)
        if not visible:
            points = np.stack([start, start + np.array([0.0, 0.0, 1e-3])])[None]
        scene.add_arrows(
            f"/overlay/{name}_direction",
            points,
            colors=rgb,
            shaft_radius=0.008,
            head_radius=0.02,
            head_length=0.04,
            visible=visible,
        )
    if decor.tool_frame:
        draw_tool_frame(scene, frame, decor.tool_axes_length_m)


def draw_tool_frame(scene: Any, frame: SceneFrame, axes_length_m: float) -> None:
    """Axes at the end effector (x red, y green, z blue); hidden without a position."""
    if frame.ee_position is None:
        scene.add_frame("/overlay/tool", visible=False)
        return
    x, y, z, w = frame.ee_quat_xyzw if frame.ee_quat_xyzw is not None else (0.0, 0.0, 0.0, 1.0)
    scene.add_frame(
        "/overlay/tool",
        wxyz=(w, x, y, z),
        position=tuple(frame.ee_position),
        axes_length=axes_length_m,
        axes_radius=axes_length_m / 15.0,
    )
