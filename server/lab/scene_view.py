"""The operator's 3D view: the robot and scene from a MuJoCo model, served by viser.

The view runs its own viser server (embedded in the operator page as an iframe, see
``SceneView.url``) and its own render thread, never the control loop: ``update`` only stores
the latest :class:`SceneFrame` (latest wins, superseded frames are dropped), and the render
thread pushes at most ``SceneViewConfig.rate_hz`` frames per second to the browsers. In pull
mode (``start(source=...)``) the render thread itself asks ``source`` for a frame each period:
:func:`adapter_source` copies a MuJoCo simulator's state under the adapter's lock;
``server.lab.arm_scene.arm_source`` poses a real arm's model from its observed joint state.

The model: a simulated station's own MuJoCo model; a real arm's description from files that
ship offline (``server.lab.arm_scene``: robosuite's xArm7); or none (``model=None``, e.g. the
6-DoF xArm, whose description does not ship), and then the view draws the tool frame, the
fence, the planned path and the commands, and says so (:class:`~server.lab.scene_overlays.SceneDecor`).
Drawn on top (``server.lab.scene_overlays``): the policy's planned chunk as a path of
end-effector positions, the human's commanded and the executed translation directions as
arrows from the end effector, each coloured by alpha (blue: policy, orange: operator).

Integration (``server.lab.app``): after ``station.start()``,
``view = server.lab.arm_scene.start_scene_view(station, SceneViewConfig(host=..., port=...))``
(None: nothing to show), ``view.close()`` on shutdown; ``GET /api/scene-view`` returns
``scene_view_info(app.state.scene_view)`` (``{"url", "port", ...}``; the page embeds
``<its own host>:<port>``). Without that route the page tries the default port 8081 on its
host, or takes ``?scene=<url>`` from its link.

Importing this module does not import viser or mujoco; ``start()`` does.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from server.core.protocol import StateSnapshot
from server.lab.scene_frame import SceneFrame, SceneViewConfig, SceneViewError, frame_from_snapshot
from server.lab.scene_overlays import SceneDecor, alpha_rgb, draw_decor, draw_frame_overlays

__all__ = [
    "SceneDecor",
    "SceneFrame",
    "SceneView",
    "SceneViewConfig",
    "SceneViewError",
    "adapter_source",
    "alpha_rgb",
    "frame_from_snapshot",
    "scene_view_info",
]

log = logging.getLogger(__name__)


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
        return {"url": None, "port": None, "frames_rendered": 0, "clients": 0, "note": ""}
    return {
        "url": view.url,
        "port": view.port,
        "frames_rendered": view.frames_rendered,
        "clients": view.n_clients,
        "note": view.decor.note,  # what the view does not draw (e.g. no arm model offline)
    }


class SceneView:
    """A viser server showing one MuJoCo model (or none); thread-safe ``update``, own render thread."""

    def __init__(
        self, model: Any | None, config: SceneViewConfig | None = None, decor: SceneDecor | None = None
    ) -> None:
        self.model = model  # mujoco.MjModel (the view keeps its own MjData), or None: overlays only
        self.config = config or SceneViewConfig()
        self.decor = decor or SceneDecor()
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
        import viser

        self._source = source
        self._server = viser.ViserServer(host=self.config.host, port=self.config.port, verbose=False)
        self._server.gui.configure_theme(control_width="small", show_logo=False, show_share_button=False)
        minimize = getattr(getattr(self._server.gui, "main_panel", None), "minimize", None)
        if callable(minimize) and not self.decor.note:  # the page has its own controls; a note shows
            minimize()
        # robosuite's light textured arenas wash out under the environment map: use direct lights.
        self._server.scene.configure_environment_map(hdri=None, environment_intensity=0.0)
        self._server.scene.configure_default_lights(enabled=True, cast_shadow=True)
        if self.model is not None:
            import mujoco
            from mjviser import ViserMujocoScene

            self._scene = ViserMujocoScene(self._server, self.model, num_envs=1)
            self._scene.camera_tracking_enabled = False  # overlays are drawn in world coordinates
            self._data = mujoco.MjData(self.model)
            mujoco.mj_kinematics(self.model, self._data)
            self._scene.update_from_mjdata(self._data)
        draw_decor(self._server, self.decor)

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
        nq = 0 if self.model is None else self.model.nq
        if frame.qpos.shape != (nq,):
            raise SceneViewError(f"qpos must have nq = {nq} values, got {frame.qpos.shape}")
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
        if self.model is not None:
            import mujoco

            data = self._data
            data.qpos[:] = frame.qpos
            if frame.mocap_pos is not None and self.model.nmocap:
                data.mocap_pos[:] = frame.mocap_pos
            if frame.mocap_quat is not None and self.model.nmocap:
                data.mocap_quat[:] = frame.mocap_quat
            mujoco.mj_kinematics(self.model, data)
        with self._server.atomic():
            if self.model is not None:
                self._scene.update_from_mjdata(self._data)
            draw_frame_overlays(self._server.scene, frame, self.config, self.decor)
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
