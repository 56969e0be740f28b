"""server.lab.scene_view without a browser: frames, validation, and what a viser client receives."""

from __future__ import annotations

import time

import numpy as np
import numpy.typing as npt
import pytest

from server.core.protocol import StateSnapshot
from server.lab.scene_view import (
    SceneFrame,
    SceneView,
    SceneViewConfig,
    SceneViewError,
    alpha_rgb,
    frame_from_snapshot,
    scene_view_info,
)

mujoco = pytest.importorskip("mujoco")
pytest.importorskip("mjviser")

ARM_XML = """
<mujoco>
  <worldbody>
    <geom type="plane" size="1 1 0.1"/>
    <body name="link" pos="0 0 0.5">
      <joint name="hinge" type="hinge" axis="0 1 0"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
    </body>
  </worldbody>
</mujoco>
"""


def _snapshot(**overrides: object) -> StateSnapshot:
    fields: dict[str, object] = {
        "tick": 1,
        "time_s": 0.1,
        "mode": "blendagger",
        "episode_state": "running",
        "group_names": ("xy", "z", "rot"),
        "alpha": (0.2, 1.0, 1.0),
        "alpha_target": (0.0, 1.0, 1.0),
        "similarity": (0.0, 1.0, 1.0),
        "magnitude": (1.0, 0.0, 0.0),
        "intervening": (True, False, False),
        "confidence": 1.0,
        "holding": False,
        "hold_reason": "",
        "controller": "op",
        "you_control": True,
        "last_input_seq": 3,
        "ee_position": (0.1, 0.0, 1.0),
        "human_command": (0.0, 1.0, 0.0, 0, 0, 0, 0),
        "executed_command": (0.0, 0.8, 0.0, 0, 0, 0, -1.0),
        "planned_path": ((0.1, 0.0, 1.0), (0.1, 0.01, 1.0), (0.1, 0.02, 1.0)),
    }
    fields.update(overrides)
    return StateSnapshot(**fields)  # type: ignore[arg-type]


def test_config_and_frames_are_validated() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        SceneViewConfig(rate_hz=120.0)
    with pytest.raises(ValueError, match="port"):
        SceneViewConfig(port=70000)
    with pytest.raises(SceneViewError, match="planned_path"):
        SceneFrame(qpos=np.zeros(1), planned_path=np.zeros((4, 2)))
    with pytest.raises(SceneViewError, match="human_dir"):
        SceneFrame(qpos=np.zeros(1), human_dir=np.zeros(6))


def test_frame_from_snapshot_takes_path_directions_and_alpha() -> None:
    frame = frame_from_snapshot([0.3], _snapshot())
    assert frame.planned_path.shape == (3, 2 + 1)
    np.testing.assert_allclose(frame.human_dir, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(frame.executed_dir, [0.0, 0.8, 0.0])
    np.testing.assert_allclose(frame.alpha, [0.2, 1.0, 1.0])
    empty = frame_from_snapshot([0.3], _snapshot(planned_path=(), human_command=(), ee_position=()))
    assert empty.planned_path.shape == (0, 3)
    assert empty.ee_position is None
    assert frame_from_snapshot([0.0], None).alpha.tolist() == [1.0]


def test_alpha_colours_run_from_operator_orange_to_policy_blue() -> None:
    assert alpha_rgb(1.0) == (31, 119, 180)
    assert alpha_rgb(0.0) == (255, 127, 14)
    assert alpha_rgb(2.0) == alpha_rgb(1.0)
    assert alpha_rgb(float("nan")) == alpha_rgb(1.0)


def _count_messages(port: int, duration_s: float) -> int:
    """Messages a viser client receives in ``duration_s`` (sync client: Playwright may own a loop)."""
    import viser
    from websockets.sync.client import connect

    count = 0
    protocol = f"viser-v{viser.__version__}"
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[protocol]) as ws:  # type: ignore[list-item]
        deadline = time.monotonic() + duration_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                ws.recv(timeout=left)
            except TimeoutError:
                break
            count += 1
    return count


def test_updates_are_rendered_at_most_at_the_rate_and_reach_a_client() -> None:
    model = mujoco.MjModel.from_xml_string(ARM_XML)
    view = SceneView(model, SceneViewConfig(port=0, rate_hz=20.0))
    assert scene_view_info(view)["port"] is None
    with view:
        assert scene_view_info(view)["port"] == view.port
        with pytest.raises(SceneViewError, match="nq"):
            view.update(np.zeros(3))
        start = time.monotonic()
        for i in range(40):  # 40 updates in ~0.4 s: at 20 Hz only ~8 can be drawn
            view.update(
                [0.05 * i],
                planned_path=np.zeros((4, 3)),
                human_dir=[1, 0, 0],
                alpha=[0.5, 1, 1],
                ee_position=[0.3, 0, 0.5],
            )
            time.sleep(0.01)
        time.sleep(0.2)
        elapsed_s = time.monotonic() - start
        assert 1 <= view.frames_rendered <= 20.0 * elapsed_s + 2
        assert view.render_errors == 0
        received = _count_messages(view.port, duration_s=1.5)
        assert received > 0
        assert view._data.qpos[0] == pytest.approx(0.05 * 39)  # the latest update won


class _CameraSim:
    """The slice of the MuJoCo adapter that ``adapter_source`` reads, over a small model."""

    def __init__(self, model: object) -> None:
        import threading
        from types import SimpleNamespace

        self.mj_data = mujoco.MjData(model)
        self.lock = threading.RLock()
        self.config = SimpleNamespace(cameras=("front",))
        self.observations = 0

    def observe(self) -> dict[str, npt.NDArray[np.uint8]]:
        self.observations += 1
        return {"front_image": np.full((24, 32, 3), 100 + self.observations, dtype=np.uint8)}


def test_camera_images_travel_at_a_fraction_of_the_frame_rate() -> None:
    from server.lab.scene_view import adapter_source

    model = mujoco.MjModel.from_xml_string(ARM_XML)
    sim = _CameraSim(model)
    source = adapter_source(sim, lambda: None, camera_every=3)
    frames = [source() for _ in range(7)]
    assert [bool(f.images) for f in frames] == [True, False, False, True, False, False, True]
    assert frames[3].images["front"][0, 0, 0] == 102
    with pytest.raises(ValueError, match="camera_every"):
        adapter_source(sim, lambda: None, camera_every=0)
    with SceneView(model, SceneViewConfig(port=0)) as view:
        view.close()
        view.start(source=adapter_source(sim, lambda: None, camera_every=2))
        time.sleep(0.5)
        assert view.images_sent >= 3
        assert view.render_errors == 0


def test_pull_source_is_read_on_the_render_thread() -> None:
    import threading

    model = mujoco.MjModel.from_xml_string(ARM_XML)
    threads: list[str] = []

    def source() -> SceneFrame:
        threads.append(threading.current_thread().name)
        return frame_from_snapshot([0.1], _snapshot())

    with SceneView(model, SceneViewConfig(port=0, rate_hz=30.0)) as view:
        view.close()  # restart in pull mode
        view.start(source=source)
        time.sleep(0.5)
        assert view.frames_rendered >= 5
    assert set(threads) == {"scene-view"}
