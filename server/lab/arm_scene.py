"""The 3D view of a station's robot: a real arm from its description and joint state, or the simulator.

Descriptions come only from files that ship offline with the project's dependencies (no
downloads): :data:`ARM_DESCRIPTIONS` maps an adapter's ``spec.name`` to one. robosuite ships an
xArm7 MJCF (``robosuite/models/assets/robots/xarm7/robot.xml``, located without importing
robosuite); no dependency ships an xArm6 model, so the 6-DoF xArm (the paper's arm) is drawn as
its tool frame, its fence, the planned path and the commands, and the view says so.

The arm is posed from the joint positions the control loop last observed
(``station.loop.latest_observation``, a dict the loop replaces each tick and never mutates), read
on the view's render thread: the view never calls the adapter, so a real arm's link sees no
extra traffic and a lost link is only ever handled by the loop.
"""

from __future__ import annotations

import importlib.util
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Final

import numpy as np

from server.core.protocol import StateSnapshot
from server.lab.scene_frame import SceneFrame, SceneViewConfig, SceneViewError, frame_from_snapshot
from server.lab.scene_overlays import SceneDecor
from server.lab.scene_view import SceneView, adapter_source

log = logging.getLogger(__name__)

EE_QUAT_KEY: Final = "robot0_eef_quat"  # (4,) xyzw, robosuite's key, which the adapters keep
# The operator's viewpoint on an arm on the floor: in front of it (+x toward the viewer), above.
ARM_CAMERA_POSITION_M: Final = (1.4, 0.0, 0.9)
ARM_CAMERA_LOOK_AT_M: Final = (0.35, 0.0, 0.2)
NO_MODEL_NOTE: Final = (
    "**{arm}: no arm model ships offline.** Shown: the tool frame (x red, y green, z blue), the "
    "fence (red box), the planned path (blue) and the commands (arrows)."
)


@dataclass(frozen=True)
class ArmDescription:
    """Where an arm's model lives: a file inside an installed package, or nowhere (None)."""

    arm: str  # the adapter's spec.name, e.g. "xarm7"
    package: str | None = None  # the package that ships the file (found, not imported)
    relative_path: str = ""  # inside that package
    n_joints: int = 0  # arm joints, the first qpos entries of the model, in the adapter's order

    def path(self) -> Path | None:
        """The model file, or None when the package is missing or ships no such file."""
        if self.package is None:
            return None
        spec = importlib.util.find_spec(self.package)
        if spec is None or spec.origin is None:
            return None
        path = Path(spec.origin).parent / self.relative_path
        return path if path.is_file() else None


ARM_DESCRIPTIONS: Final[dict[str, ArmDescription]] = {
    "xarm7": ArmDescription("xarm7", "robosuite", "models/assets/robots/xarm7/robot.xml", n_joints=7),
    "xarm6": ArmDescription("xarm6"),  # no offline model: tool frame, fence, path and commands
}


def load_arm_model(description: ArmDescription) -> Any:
    """The arm's ``mujoco.MjModel`` on a floor plane; :class:`SceneViewError` if it has no file."""
    import mujoco

    path = description.path()
    if path is None:
        where = description.package or "no package ships one"
        raise SceneViewError(f"no model of {description.arm} is installed ({where})")
    spec = mujoco.MjSpec.from_file(str(path))
    floor = spec.worldbody.add_geom()
    floor.name = "blendagger_floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [1.0, 1.0, 0.01]
    floor.rgba = [0.85, 0.85, 0.85, 1.0]
    model = spec.compile()
    if model.nq < description.n_joints:
        raise SceneViewError(
            f"{path} has {model.nq} joint positions, {description.arm} needs {description.n_joints}"
        )
    return model


def arm_source(
    observation: Callable[[], Mapping[str, Any]],
    snapshot: Callable[[], StateSnapshot | None],
    joint_key: str,
    nq: int,
    n_joints: int,
) -> Callable[[], SceneFrame | None]:
    """Pull-mode source: the arm posed from ``observation()[joint_key]``, the overlays from the snapshot.

    ``nq`` is the model's (0: no model, only the tool frame); its first ``n_joints`` positions
    are the arm's joints. An observation without finite joints keeps the last pose.
    """
    last_qpos = np.zeros(nq)

    def read() -> SceneFrame | None:
        nonlocal last_qpos
        latest = observation()
        joints = np.asarray(latest.get(joint_key, ()), dtype=np.float64).ravel()
        if nq and joints.size >= n_joints and np.all(np.isfinite(joints[:n_joints])):
            qpos = last_qpos.copy()
            qpos[:n_joints] = joints[:n_joints]
            last_qpos = qpos
        frame = frame_from_snapshot(last_qpos, snapshot())
        quat = np.asarray(latest.get(EE_QUAT_KEY, ()), dtype=np.float64).ravel()
        if quat.shape == (4,) and np.all(np.isfinite(quat)) and np.linalg.norm(quat) > 0.5:
            frame = replace(frame, ee_quat_xyzw=quat / np.linalg.norm(quat))
        return frame

    return read


def _arm_config(adapter: Any) -> SceneDecor:
    config = getattr(adapter, "config", None)
    lo, hi = getattr(config, "workspace_min_m", None), getattr(config, "workspace_max_m", None)
    if lo is None or hi is None:
        return SceneDecor(tool_frame=True)
    return SceneDecor(tool_frame=True, fence_min_m=tuple(lo), fence_max_m=tuple(hi))


def scene_view_for_station(
    station: Any, config: SceneViewConfig
) -> tuple[SceneView, Callable[[], SceneFrame | None]] | None:
    """The view of ``station``'s robot and its pull source, or None when there is nothing to draw.

    A simulator (an adapter with ``mj_model``) shows its own model; an arm of
    :data:`ARM_DESCRIPTIONS` its description posed from the observed joints, or, without one
    offline, the tool frame with a note saying so. Other adapters (the fake) get no view.
    """
    adapter = station.adapter
    simulator = SceneView.for_adapter(adapter, config)
    if simulator is not None:
        return simulator, adapter_source(adapter, station.snapshot)
    spec = adapter.spec
    description = ARM_DESCRIPTIONS.get(spec.name)
    if description is None:
        return None
    decor = _arm_config(adapter)
    model = load_arm_model(description) if description.path() is not None else None
    if model is None:
        decor = replace(decor, floor_grid=True, note=NO_MODEL_NOTE.format(arm=description.arm))
    viewpoint = replace(
        config, camera_position_m=ARM_CAMERA_POSITION_M, camera_look_at_m=ARM_CAMERA_LOOK_AT_M
    )
    view = SceneView(model, viewpoint, decor)
    source = arm_source(
        lambda: station.loop.latest_observation,
        station.snapshot,
        spec.joint_position_key,
        0 if model is None else model.nq,
        description.n_joints,
    )
    return view, source


def start_scene_view(station: Any, config: SceneViewConfig) -> SceneView | None:
    """Start the view of ``station``'s robot (None: nothing to draw, or it did not start)."""
    try:
        found = scene_view_for_station(station, config)
    except Exception as exc:  # the 3D view is a convenience: the station runs without it
        log.warning("3D scene view not available: %s", exc)
        return None
    if found is None:
        return None
    view, source = found
    try:
        view.start(source=source)
    except Exception as exc:
        log.warning("3D scene view did not start: %s", exc)
        view.close()
        return None
    return view
