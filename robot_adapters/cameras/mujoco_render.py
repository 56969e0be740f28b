"""Rendered MuJoCo cameras (robosuite's ``agentview``, ``robot0_eye_in_hand``, ...) through
``mujoco.Renderer``, so simulated and real stations share one camera path.

Threading, the choice made: the camera renders on its own capture thread, from its own
``MjData``. Each frame it takes a *snapshot* of the simulation state (time, qpos, qvel, act,
mocap poses: a few hundred bytes for Lift) from an ``MjStateSource`` and runs
``mj_fwdPosition`` on its copy, so the simulation is never read while it steps and the
control loop never renders. Two sources:

- ``LockedMjState`` (the default): copies under the lock the stepping thread already holds
  while it steps (``MujocoAdapter.lock``). The loop waits at most one copy (about 20 us on
  Lift), only when the two meet, and does no work of its own for the camera.
- ``PublishedMjState``: the loop calls ``publish(model, data)`` after each step and the
  camera renders the newest published snapshot; no lock is shared, but the loop pays one
  copy every tick whether or not a camera renders.

The GL context is created on the capture thread (``MUJOCO_GL=egl`` for headless machines; it
is read when ``mujoco`` is first imported). A snapshot's time is the frame's capture time;
the device timestamp is the simulation time. Geom groups: MuJoCo shows 0-2 by default;
robosuite keeps collision meshes in group 0 and hides them (``ROBOSUITE_VISIBLE_GEOM_GROUPS``).
"""

from __future__ import annotations

import abc
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from robot_adapters.cameras.base import (
    CameraDependencyMissing,
    CameraFault,
    CameraNotConnected,
    CameraNotFound,
    CameraSpec,
    FrameSource,
    RawCapture,
    now_stamps,
)

FloatArray = npt.NDArray[np.float64]
MUJOCO_DEFAULT_GEOM_GROUPS: Final = (0, 1, 2)
ROBOSUITE_VISIBLE_GEOM_GROUPS: Final = (1, 2)  # group 0 holds robosuite's collision meshes
_N_GEOM_GROUPS: Final = 6


@dataclass(frozen=True, eq=False)
class MjStateSnapshot:
    """The part of an ``MjData`` a renderer needs, copied at one instant."""

    model: Any  # the mujoco.MjModel this state belongs to
    time_s: float  # simulation time
    qpos: FloatArray  # (nq,)
    qvel: FloatArray  # (nv,)
    act: FloatArray  # (na,)
    mocap_pos: FloatArray  # (nmocap, 3)
    mocap_quat: FloatArray  # (nmocap, 4)
    taken_monotonic_s: float
    taken_wall_s: float


def take_snapshot(model: Any, data: Any) -> MjStateSnapshot:
    """Copy ``data``'s state; the caller makes sure nothing steps ``data`` meanwhile."""
    mono_s, wall_s = now_stamps()
    return MjStateSnapshot(
        model=model,
        time_s=float(data.time),
        qpos=np.array(data.qpos, dtype=np.float64),
        qvel=np.array(data.qvel, dtype=np.float64),
        act=np.array(data.act, dtype=np.float64),
        mocap_pos=np.array(data.mocap_pos, dtype=np.float64),
        mocap_quat=np.array(data.mocap_quat, dtype=np.float64),
        taken_monotonic_s=mono_s,
        taken_wall_s=wall_s,
    )


class MjStateSource(abc.ABC):
    @abc.abstractmethod
    def snapshot(self) -> MjStateSnapshot | None:
        """A consistent copy of the current state; None if there is none yet."""


class LockedMjState(MjStateSource):
    """Snapshots taken under ``lock``, which whoever steps the simulation holds while stepping."""

    def __init__(self, model_and_data: Callable[[], tuple[Any, Any]], lock: Any) -> None:
        self._model_and_data = model_and_data
        self._lock = lock

    @classmethod
    def of_adapter(cls, adapter: Any) -> LockedMjState:
        """From a connected ``MujocoAdapter`` (its ``mj_model``, ``mj_data`` and ``lock``)."""
        return cls(lambda: (adapter.mj_model, adapter.mj_data), adapter.lock)

    @classmethod
    def of_robosuite_env(cls, env: Any, lock: Any) -> LockedMjState:
        """From a robosuite environment stepped under ``lock``."""
        return cls(lambda: (env.sim.model._model, env.sim.data._data), lock)

    @classmethod
    def of_model_data(cls, model: Any, data: Any, lock: Any) -> LockedMjState:
        return cls(lambda: (model, data), lock)

    def snapshot(self) -> MjStateSnapshot | None:
        with self._lock:
            model, data = self._model_and_data()
            return take_snapshot(model, data)


class PublishedMjState(MjStateSource):
    """Latest-wins snapshots that the stepping thread publishes after each step."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._latest: MjStateSnapshot | None = None

    def publish(self, model: Any, data: Any) -> None:
        snapshot = take_snapshot(model, data)
        with self._lock:
            self._latest = snapshot

    def snapshot(self) -> MjStateSnapshot | None:
        with self._lock:
            return self._latest


@dataclass(frozen=True)
class MujocoCameraConfig:
    """``camera``: a camera name in the model; ``name``: the camera's name in the station."""

    camera: str = "agentview"
    width_px: int = 128
    height_px: int = 128
    fps: float = 30.0
    visible_geom_groups: tuple[int, ...] = MUJOCO_DEFAULT_GEOM_GROUPS
    name: str | None = None  # None: the MuJoCo camera's name

    @property
    def spec(self) -> CameraSpec:
        return CameraSpec(self.name or self.camera, self.width_px, self.height_px, self.fps)

    def __post_init__(self) -> None:
        _ = self.spec  # validates name, size and rate
        if not set(self.visible_geom_groups) <= set(range(_N_GEOM_GROUPS)):
            raise ValueError(f"visible_geom_groups must be within 0..{_N_GEOM_GROUPS - 1}")


class MujocoFrameSource(FrameSource):
    def __init__(self, config: MujocoCameraConfig, state: MjStateSource) -> None:
        self.config = config
        self._state = state
        self._spec = config.spec
        self._mujoco: Any = None
        self._model: Any = None
        self._data: Any = None
        self._renderer: Any = None
        self._scene_option: Any = None
        self._next_due_s = 0.0

    @property
    def spec(self) -> CameraSpec:
        return self._spec

    def open(self) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        try:
            import mujoco
        except ImportError as exc:
            raise CameraDependencyMissing("MuJoCo cameras need mujoco: pip install -e '.[sim]'") from exc
        self._mujoco = mujoco
        self._scene_option = mujoco.MjvOption()
        for group in range(_N_GEOM_GROUPS):
            self._scene_option.geomgroup[group] = int(group in self.config.visible_geom_groups)
        snapshot = self._state.snapshot()
        if snapshot is not None:  # else the first published snapshot prepares the renderer
            self._prepare(snapshot.model)
        self._next_due_s = time.monotonic()

    def read(self) -> RawCapture | None:
        if self._mujoco is None:
            raise CameraNotConnected(f"camera {self._spec.name}: open() first")
        mujoco = self._mujoco
        wait_s = self._next_due_s - time.monotonic()
        if wait_s > 0:
            time.sleep(wait_s)
        self._next_due_s = max(self._next_due_s + 1.0 / self._spec.fps, time.monotonic())
        snapshot = self._state.snapshot()
        if snapshot is None:
            return None
        if snapshot.model is not self._model:
            self._prepare(snapshot.model)
        data = self._data
        data.time = snapshot.time_s
        data.qpos[:] = snapshot.qpos
        data.qvel[:] = snapshot.qvel
        data.act[:] = snapshot.act
        data.mocap_pos[:] = snapshot.mocap_pos
        data.mocap_quat[:] = snapshot.mocap_quat
        mujoco.mj_fwdPosition(self._model, data)
        self._renderer.update_scene(data, camera=self.config.camera, scene_option=self._scene_option)
        image = np.array(self._renderer.render(), dtype=np.uint8, copy=True)  # (h, w, 3) RGB
        return RawCapture(
            image=image,
            captured_monotonic_s=snapshot.taken_monotonic_s,
            captured_wall_s=snapshot.taken_wall_s,
            device_timestamp_s=snapshot.time_s,
        )

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = None
        self._model = None
        self._data = None

    def _prepare(self, model: Any) -> None:
        """A renderer and an ``MjData`` for ``model`` (again after a hard reset changed it)."""
        mujoco = self._mujoco
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, self.config.camera) < 0:
            names = ", ".join(model.camera(i).name for i in range(model.ncam)) or "none"
            raise CameraNotFound(
                f"camera {self._spec.name}: the model has no camera {self.config.camera!r}; cameras: {names}"
            )
        offscreen = (model.vis.global_.offwidth, model.vis.global_.offheight)
        if self.config.width_px > offscreen[0] or self.config.height_px > offscreen[1]:
            raise CameraFault(
                f"camera {self._spec.name}: {self.config.width_px}x{self.config.height_px} exceeds the "
                f"model's offscreen buffer {offscreen[0]}x{offscreen[1]}; raise <visual><global "
                "offwidth=... offheight=...> in the model or lower the camera's resolution"
            )
        if self._renderer is not None:
            self._renderer.close()
        try:
            self._renderer = mujoco.Renderer(model, self.config.height_px, self.config.width_px)
        except Exception as exc:
            raise CameraDependencyMissing(
                f"camera {self._spec.name}: MuJoCo could not create an offscreen GL context "
                f"(MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r}: {exc}); on a headless machine set "
                "MUJOCO_GL=egl (or osmesa) before mujoco is first imported"
            ) from exc
        self._model = model
        self._data = mujoco.MjData(model)
