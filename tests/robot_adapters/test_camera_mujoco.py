"""MuJoCo cameras: robosuite Lift's agentview rendered at 128x128 on the capture thread
(``MUJOCO_GL=egl``), from state snapshots taken under the adapter's lock or published by the
stepping thread."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # read when mujoco is first imported

import threading
from collections.abc import Iterator

import numpy as np
import pytest

from robot_adapters.cameras import (
    ROBOSUITE_VISIBLE_GEOM_GROUPS,
    CameraNotFound,
    CaptureConfig,
    LockedMjState,
    MujocoCameraConfig,
    PublishedMjState,
    make_camera,
)
from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig

pytest.importorskip("robosuite")
mujoco = pytest.importorskip("mujoco")


def _gl_available() -> str:
    """'' if an offscreen GL context can be made here, else why not."""
    try:
        context = mujoco.GLContext(16, 16)
        context.make_current()
        context.free()
    except Exception as exc:
        return f"no offscreen GL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): {exc}"
    return ""


@pytest.fixture(scope="module")
def lift() -> Iterator[MujocoAdapter]:
    reason = _gl_available()
    if reason:
        pytest.skip(reason)
    adapter = MujocoAdapter(MujocoConfig(task="lift"))
    adapter.connect()
    yield adapter
    adapter.close()


def agentview() -> MujocoCameraConfig:
    return MujocoCameraConfig(
        camera="agentview",
        width_px=128,
        height_px=128,
        fps=10.0,
        visible_geom_groups=ROBOSUITE_VISIBLE_GEOM_GROUPS,
    )


def test_agentview_renders_lift_at_128(lift: MujocoAdapter) -> None:
    lift.reset(0)
    camera = make_camera(agentview(), mujoco_state=LockedMjState.of_adapter(lift))
    with camera:
        frame = camera.wait_for_frame(30.0)
        assert camera.spec.name == "agentview" and (camera.spec.width, camera.spec.height) == (128, 128)
    assert frame.image.shape == (128, 128, 3) and frame.image.dtype == np.uint8
    assert frame.image.std() > 20  # not blank: table, floor, cube, robot
    assert len(np.unique(frame.image.reshape(-1, 3), axis=0)) > 200
    # The red cube sits on the white table in the lower half of agentview.
    red = (frame.image[..., 0] > 120) & (frame.image[..., 1] < 80) & (frame.image[..., 2] < 80)
    rows = np.nonzero(red)[0]
    assert rows.size > 10 and rows.mean() > 64
    assert frame.device_timestamp_s == pytest.approx(float(lift.mj_data.time))


def test_renders_follow_the_simulation_and_render_off_the_stepping_thread(lift: MujocoAdapter) -> None:
    lift.reset(0)
    state = LockedMjState.of_adapter(lift)
    wrist = MujocoCameraConfig(
        camera="robot0_eye_in_hand",
        width_px=64,
        height_px=64,
        fps=15.0,
        visible_geom_groups=ROBOSUITE_VISIBLE_GEOM_GROUPS,
    )
    with make_camera(wrist, mujoco_state=state) as camera:
        before = camera.wait_for_frame(30.0)
        render_threads = {t.name for t in threading.enumerate()}
        assert "camera-robot0_eye_in_hand" in render_threads
        for _ in range(20):  # move the hand down and sideways: the wrist view changes
            lift.command(np.array([0.0, 0.8, -0.8, 0.0, 0.0, 0.0, -1.0]))
        sim_time = float(lift.mj_data.time)
        after = camera.wait_for_frame(30.0, after_index=before.index)
        while after.device_timestamp_s is not None and after.device_timestamp_s < sim_time:
            after = camera.wait_for_frame(30.0, after_index=after.index)
    assert np.abs(after.image.astype(int) - before.image.astype(int)).mean() > 5


def test_published_snapshots_and_unknown_camera(lift: MujocoAdapter) -> None:
    lift.reset(1)
    published = PublishedMjState()
    camera = make_camera(agentview(), CaptureConfig(open_timeout_s=30.0), mujoco_state=published)
    with camera:
        assert camera.latest() is None  # nothing published yet: nothing rendered
        with lift.lock:
            published.publish(lift.mj_model, lift.mj_data)
        frame = camera.wait_for_frame(30.0)
        assert frame.image.std() > 20
    missing = MujocoCameraConfig(camera="no_such_camera", width_px=32, height_px=32)
    with pytest.raises(CameraNotFound, match="agentview"):
        make_camera(missing, mujoco_state=LockedMjState.of_adapter(lift)).connect()
