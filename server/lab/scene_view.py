"""The operator's 3D view: the robot and scene from the adapter's MuJoCo model, served by viser.

The view runs its own viser server (embedded in the operator page as an iframe, see
``SceneView.url``) and its own render thread, never the control loop: ``update`` only stores
the latest :class:`SceneFrame` (latest wins, superseded frames are dropped), and the render
thread pushes at most ``SceneViewConfig.rate_hz`` frames per second to the browsers. In pull
mode (``start(source=...)``) the render thread itself asks ``source`` for a frame each period,
e.g. :func:`adapter_source`, which copies the simulator state under the adapter's lock.

Drawn on top of the MuJoCo bodies (rendered with mjviser): the policy's planned chunk as a
path of end-effector positions, the human's commanded and the executed translation directions
as arrows from the end effector, each coloured by alpha (blue: policy, orange: operator).

Integration (``server.lab.app``): after ``station.start()``::

    view = SceneView.for_adapter(station.adapter, SceneViewConfig(host=..., port=...))
    view.start(source=adapter_source(station.adapter, station.snapshot))   # None: no MuJoCo
    ...
    view.close()

and, for the operator page to find the view, an open route returning
``scene_view_info(app.state.scene_view)`` at ``GET /api/scene-view`` (``{"url", "port", ...}``;
the page embeds ``<its own host>:<port>``). Without that route the page tries the default port
8081 on its host, or takes ``?scene=<url>`` from its link.

Importing this module does not import viser or mujoco; ``start()`` does.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from server.core.protocol import StateSnapshot

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

POLICY_RGB = np.array([31.0, 119.0, 180.0])  # alpha = 1
HUMAN_RGB = np.array([255.0, 127.0, 14.0])  # alpha = 0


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

    qpos: FloatArray  # (nq,)
    mocap_pos: FloatArray | None = None  # (nmocap, 3)
    mocap_quat: FloatArray | None = None  # (nmocap, 4) wxyz
    ee_position: FloatArray | None = None  # (3,) metres, world frame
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


def adapter_source(
    adapter: Any, snapshot: Callable[[], StateSnapshot | None], camera_every: int = 6
) -> Callable[[], SceneFrame]:
    """Pull-mode source for a MuJoCo adapter exposing ``mj_data`` and ``lock``.

    The copy is taken under the adapter's lock (held for a few microseconds), on the view's
    render thread. When the adapter renders cameras (``adapter.config.cameras``), every
    ``camera_every``-th frame also carries their latest images (5 Hz at the default 30 Hz),
    copied from ``adapter.observe()``, which only reads the last step's observation.
    """
    if camera_every < 1:
        raise ValueError("camera_every must be >= 1")
    cameras = tuple(getattr(getattr(adapter, "config", None), "cameras", ()) or ())
    count = 0

    def read() -> SceneFrame:
        nonlocal count
        images: dict[str, npt.NDArray[np.uint8]] = {}
        with adapter.lock:
            data = adapter.mj_data
            qpos = data.qpos.copy()
            mocap_pos = data.mocap_pos.copy() if data.mocap_pos.size else None
            mocap_quat = data.mocap_quat.copy() if data.mocap_quat.size else None
            if cameras and count % camera_every == 0:
                observation = adapter.observe()
                images = {c: observation[f"{c}_image"] for c in cameras if f"{c}_image" in observation}
        count += 1
        frame = frame_from_snapshot(qpos, snapshot(), mocap_pos, mocap_quat)
        return dataclasses.replace(frame, images=images) if images else frame

    return read


def scene_view_info(view: SceneView | None) -> dict[str, Any]:
    """What ``GET /api/scene-view`` returns to the operator page: where to embed the 3D view.

    The page builds the iframe URL from ``port`` on its own host name (so a remote operator
    reaches it), falling back to ``url``. ``None`` values: no 3D view on this station.
    """
    if view is None or view._server is None:
        return {"url": None, "port": None, "frames_rendered": 0, "clients": 0}
    return {
        "url": view.url,
        "port": view.port,
        "frames_rendered": view.frames_rendered,
        "clients": view.n_clients,
    }


def alpha_rgb(alpha: float) -> tuple[int, int, int]:
    """Colour of a given alpha: policy blue at 1, operator orange at 0."""
    a = min(1.0, max(0.0, alpha)) if math.isfinite(alpha) else 1.0
    rgb = a * POLICY_RGB + (1.0 - a) * HUMAN_RGB
    r, g, b = (int(v) for v in np.rint(rgb))
    return (r, g, b)


class SceneView:
    """A viser server showing one MuJoCo model; thread-safe ``update``, own render thread."""

    def __init__(self, model: Any, config: SceneViewConfig | None = None) -> None:
        self.model = model  # mujoco.MjModel; the view keeps its own MjData
        self.config = config or SceneViewConfig()
        self._latest: SceneFrame | None = None
        self._new_frame = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._source: Callable[[], SceneFrame | None] | None = None
        self._server: Any = None
        self._scene: Any = None
        self._data: Any = None
        self.frames_rendered = 0
        self.images_sent = 0
        self.render_errors = 0
        self._image_handles: dict[str, Any] = {}

    @classmethod
    def for_adapter(cls, adapter: Any, config: SceneViewConfig | None = None) -> SceneView | None:
        """A view of ``adapter``'s simulator, or None if it exposes no MuJoCo model."""
        try:
            model = adapter.mj_model
        except (AttributeError, RuntimeError):
            return None
        return cls(model, config)

    # ---------------------------------------------------------------- lifecycle

    def start(self, source: Callable[[], SceneFrame | None] | None = None) -> None:
        """Start the viser server and the render thread (pull from ``source`` if given)."""
        if self._thread is not None:
            return
        import mujoco
        import viser
        from mjviser import ViserMujocoScene

        self._source = source
        self._server = viser.ViserServer(host=self.config.host, port=self.config.port, verbose=False)
        self._server.gui.configure_theme(control_width="small", show_logo=False, show_share_button=False)
        minimize = getattr(getattr(self._server.gui, "main_panel", None), "minimize", None)
        if callable(minimize):  # the operator page has its own controls; cameras expand it
            minimize()
        self._scene = ViserMujocoScene(self._server, self.model, num_envs=1)
        self._scene.camera_tracking_enabled = False  # overlays are drawn in world coordinates
        # robosuite's light textured arenas wash out under the environment map: use direct lights.
        self._server.scene.configure_environment_map(hdri=None, environment_intensity=0.0)
        self._server.scene.configure_default_lights(enabled=True, cast_shadow=True)
        self._data = mujoco.MjData(self.model)
        mujoco.mj_kinematics(self.model, self._data)
        self._scene.update_from_mjdata(self._data)

        self._server.on_client_connect(self._on_client_connect)

        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="scene-view", daemon=True)
        self._thread.start()
        log.info("3D view at %s", self.url)

    def _on_client_connect(self, client: Any) -> None:
        # The operator's viewpoint: facing the robot from its front (+x toward the viewer).
        client.camera.position = self.config.camera_position_m
        client.camera.look_at = self.config.camera_look_at_m

    def close(self) -> None:
        self._stop.set()
        with self._new_frame:
            self._new_frame.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    def __enter__(self) -> SceneView:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    @property
    def port(self) -> int:
        """The port viser listens on (the chosen one when configured with 0)."""
        if self._server is None:
            raise SceneViewError("SceneView.port is known after start()")
        return int(self._server.get_port())

    @property
    def url(self) -> str:
        host = self.config.host if self.config.host not in ("0.0.0.0", "::") else "127.0.0.1"
        return f"http://{host}:{self.port}/"

    @property
    def n_clients(self) -> int:
        return 0 if self._server is None else len(self._server.get_clients())

    # ---------------------------------------------------------------- updates

    def update(
        self,
        qpos: npt.ArrayLike,
        planned_path: npt.ArrayLike | None = None,
        human_dir: npt.ArrayLike | None = None,
        executed_dir: npt.ArrayLike | None = None,
        alpha: npt.ArrayLike | None = None,
        ee_position: npt.ArrayLike | None = None,
    ) -> None:
        """Store the latest state (never blocks on rendering); shapes as in :class:`SceneFrame`."""
        frame = SceneFrame(
            qpos=np.array(qpos, dtype=np.float64).ravel(),
            ee_position=None if ee_position is None else np.array(ee_position, dtype=np.float64),
            planned_path=np.zeros((0, 3))
            if planned_path is None
            else np.array(planned_path, dtype=np.float64).reshape(-1, 3),
            human_dir=np.zeros(3) if human_dir is None else np.array(human_dir, dtype=np.float64),
            executed_dir=np.zeros(3) if executed_dir is None else np.array(executed_dir, dtype=np.float64),
            alpha=np.ones(1) if alpha is None else np.array(alpha, dtype=np.float64).ravel(),
        )
        self.update_frame(frame)

    def update_frame(self, frame: SceneFrame) -> None:
        if frame.qpos.shape != (self.model.nq,):
            raise SceneViewError(f"qpos must have nq = {self.model.nq} values, got {frame.qpos.shape}")
        with self._new_frame:
            self._latest = frame
            self._new_frame.notify()

    # ---------------------------------------------------------------- render thread

    def _run(self) -> None:
        period_s = 1.0 / self.config.rate_hz
        next_s = time.monotonic()
        while not self._stop.is_set():
            frame = self._next_frame(timeout_s=period_s)
            if frame is not None:
                try:
                    self._render(frame)
                    self.frames_rendered += 1
                except Exception:  # a browser going away must not end the view
                    self.render_errors += 1
                    log.exception("3D view frame failed")
            next_s = max(next_s + period_s, time.monotonic())
            self._stop.wait(max(0.0, next_s - time.monotonic()))

    def _next_frame(self, timeout_s: float) -> SceneFrame | None:
        if self._source is not None:
            try:
                return self._source()
            except Exception:
                self.render_errors += 1
                log.exception("3D view source failed")
                return None
        with self._new_frame:
            if self._latest is None:
                self._new_frame.wait(timeout_s)
            frame, self._latest = self._latest, None
        return frame

    def _render(self, frame: SceneFrame) -> None:
        import mujoco

        data = self._data
        data.qpos[:] = frame.qpos
        if frame.mocap_pos is not None and self.model.nmocap:
            data.mocap_pos[:] = frame.mocap_pos
        if frame.mocap_quat is not None and self.model.nmocap:
            data.mocap_quat[:] = frame.mocap_quat
        mujoco.mj_kinematics(self.model, data)
        with self._server.atomic():
            self._scene.update_from_mjdata(data)
            self._draw_overlays(frame)
        for camera, image in frame.images.items():
            handle = self._image_handles.get(camera)
            if handle is None:  # first image: show the panel that holds the camera views
                self._image_handles[camera] = self._server.gui.add_image(image, label=camera, format="jpeg")
                expand = getattr(getattr(self._server.gui, "main_panel", None), "expand", None)
                if callable(expand):
                    expand()
            else:
                handle.image = image
            self.images_sent += 1

    def _draw_overlays(self, frame: SceneFrame) -> None:
        scene = self._server.scene
        cfg = self.config
        translation_alpha = float(np.min(frame.alpha[: min(2, frame.alpha.size)]))
        path = frame.planned_path
        if path.shape[0] >= 2:
            segments = np.stack([path[:-1], path[1:]], axis=1)  # (k-1, 2, 3)
            scene.add_line_segments(
                "/overlay/planned_path",
                segments,
                colors=alpha_rgb(1.0),
                thickness=cfg.path_thickness_m,
            )
        else:
            scene.add_line_segments(
                "/overlay/planned_path", np.zeros((1, 2, 3)), colors=(0, 0, 0), visible=False
            )
        origin = frame.ee_position if frame.ee_position is not None else (path[0] if len(path) else None)
        for name, direction, rgb in (
            ("human", frame.human_dir, tuple(int(c) for c in HUMAN_RGB)),
            ("executed", frame.executed_dir, alpha_rgb(translation_alpha)),
        ):
            visible = origin is not None and float(np.linalg.norm(direction)) > 1e-3
            start = np.zeros(3) if origin is None else origin
            points = np.stack([start, start + cfg.arrow_length_m * direction])[None]  # (1, 2, 3)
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
