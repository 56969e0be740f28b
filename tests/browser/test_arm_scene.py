"""The 3D view of a real arm (``server.lab.arm_scene``) without a browser: the xArm7 from robosuite's
MJCF posed from the loop's observed joints, the 6-DoF xArm as its tool frame (no model offline).

The station is the real one of ``examples/stations/xarm_fake.toml`` (the xArm adapter on its SDK
fake; no cameras here), its 30 Hz loop on its thread; a viser websocket client checks that the
view reaches a browser.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.lab.arm_scene import (
    ARM_DESCRIPTIONS,
    EE_QUAT_KEY,
    ArmDescription,
    arm_source,
    load_arm_model,
    scene_view_for_station,
    start_scene_view,
)
from server.lab.scene_frame import SceneViewConfig, SceneViewError
from server.lab.scene_overlays import SceneDecor, box_segments
from tests.browser.test_scene_view import _count_messages

mujoco = pytest.importorskip("mujoco")
pytest.importorskip("mjviser")

pytestmark = pytest.mark.timeout(120)
STATION_FILE = Path(__file__).resolve().parents[2] / "examples" / "stations" / "xarm_fake.toml"
JOINTS = "robot0_joint_pos"


@pytest.fixture(params=[7, 6], ids=["xarm7", "xarm6"])
def xarm_station(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Any]:
    from server.cli.station_build import build_adapter, build_policy
    from server.cli.station_file import load_station_file
    from server.station.station import Station

    setup = load_station_file(STATION_FILE)
    assert setup.xarm is not None
    setup = dataclasses.replace(
        setup,
        policy="scripted",
        cameras=(),
        xarm=dataclasses.replace(setup.xarm, dof=request.param),
        station=dataclasses.replace(setup.station, recorder_dir=tmp_path / "episodes"),
    )
    adapter = build_adapter(setup)
    station = Station(setup.station, adapter, build_policy(setup, adapter, None))
    station.start()
    try:
        yield station
    finally:
        station.close()


def _wait(predicate: Any, timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if value := predicate():
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def _teleop(station: Any, twist: tuple[float, ...], duration_s: float) -> None:
    """An operator (staff) episode with ``twist`` held for ``duration_s``, then stopped."""
    from server.core.episode_format import EpisodeSource
    from server.core.protocol import OperatorInput
    from server.station.operator_session import ClientInfo

    station.sessions.connect(ClientInfo("arm-test", "arm-test", "staff"))
    assert station.sessions.claim("arm-test")
    station.start_episode(
        episode_id=f"arm-{time.monotonic_ns()}",
        task="lift",
        seed=None,
        source=EpisodeSource.COLLECTION,
        metadata={},
    )
    end_s, seq = time.monotonic() + duration_s, 0
    while time.monotonic() < end_s:
        station.submit_operator_input("arm-test", OperatorInput(seq=seq, twist=twist))
        seq += 1
        time.sleep(1 / 60)
    station.stop_episode()
    station.sessions.disconnect("arm-test")


def test_the_xarm7_model_ships_with_robosuite_and_the_xarm6_has_none() -> None:
    xarm7 = ARM_DESCRIPTIONS["xarm7"]
    path = xarm7.path()
    assert path is not None and path.name == "robot.xml" and "robosuite" in path.parts
    model = load_arm_model(xarm7)
    assert model.nq == 7 and model.njnt == 7
    names = [model.geom(i).name for i in range(model.ngeom)]
    assert "blendagger_floor" in names  # an arm alone in space is hard to read
    assert ARM_DESCRIPTIONS["xarm6"].path() is None
    with pytest.raises(SceneViewError, match="xarm6"):
        load_arm_model(ARM_DESCRIPTIONS["xarm6"])
    assert ArmDescription("x", "no_such_package_here", "a.xml").path() is None


def test_the_arm_is_posed_from_the_joints_the_loop_observed(xarm_station: Any) -> None:
    found = scene_view_for_station(xarm_station, SceneViewConfig(port=0, rate_hz=30.0))
    assert found is not None
    view, source = found
    dof = xarm_station.adapter.config.dof
    observed = _wait(
        lambda: (
            xarm_station.loop.latest_observation.get(JOINTS) is not None
            and xarm_station.loop.latest_observation
        ),
        5,
        "an observation",
    )
    frame = source()
    assert frame is not None
    if dof == 7:
        assert view.model is not None and view.model.nq == 7
        np.testing.assert_allclose(frame.qpos, observed[JOINTS][:7])
        assert view.decor.note == ""
    else:
        assert view.model is None and frame.qpos.shape == (0,)
        assert "xarm6" in view.decor.note and "no arm model" in view.decor.note
    assert view.decor.tool_frame
    assert view.decor.fence_min_m == tuple(xarm_station.adapter.config.workspace_min_m)
    np.testing.assert_allclose(frame.ee_position, observed["robot0_eef_pos"], atol=0.01)
    assert frame.ee_quat_xyzw is not None and abs(np.linalg.norm(frame.ee_quat_xyzw) - 1) < 1e-9
    with view:
        view.close()
        view.start(source=source)
        # The fake arm's joints follow its TCP: an operator moves it, and the view follows the loop.
        _teleop(xarm_station, twist=(0.0, 1.0, 0.5, 0.0, 0.0, 0.0), duration_s=0.6)
        moved = _wait(
            lambda: (
                (o := xarm_station.loop.latest_observation)[JOINTS] is not observed[JOINTS]
                and not np.allclose(o[JOINTS], observed[JOINTS])
                and o
            ),
            5,
            "the loop observing the moved arm",
        )
        rendered = view.frames_rendered
        _wait(lambda: view.frames_rendered > rendered + 3, 5, "frames rendered after the move")
        if dof == 7:
            latest = xarm_station.loop.latest_observation[JOINTS][:7]
            np.testing.assert_allclose(view._data.qpos, latest, atol=1e-9)
            assert not np.allclose(view._data.qpos, observed[JOINTS][:7])
        moved_by_m = moved["robot0_eef_pos"] - observed["robot0_eef_pos"]
        assert moved_by_m[1] > 0.01 and moved_by_m[2] > 0.005, moved_by_m
        assert view.render_errors == 0
        assert _count_messages(view.port, duration_s=1.0) > 0  # a browser receives the scene


def test_start_scene_view_serves_the_arm_and_says_what_it_cannot_draw(xarm_station: Any) -> None:
    from server.lab.scene_view import scene_view_info

    view = start_scene_view(xarm_station, SceneViewConfig(port=0))
    assert view is not None
    try:
        info = scene_view_info(view)
        assert info["port"] == view.port
        assert ("no arm model" in info["note"]) == (xarm_station.adapter.config.dof == 6)
        _wait(lambda: view.frames_rendered >= 3, 5, "frames rendered")
    finally:
        view.close()


def test_arm_source_keeps_the_last_pose_on_bad_joints_and_ignores_a_bad_quaternion() -> None:
    observation: dict[str, Any] = {JOINTS: np.arange(7.0), EE_QUAT_KEY: np.array([0.0, 0.0, 0.0, 2.0])}
    source = arm_source(lambda: observation, lambda: None, JOINTS, nq=7, n_joints=7)
    first = source()
    assert first is not None
    np.testing.assert_allclose(first.qpos, np.arange(7.0))
    np.testing.assert_allclose(first.ee_quat_xyzw, [0, 0, 0, 1])  # normalised
    observation = {JOINTS: np.full(7, np.nan), EE_QUAT_KEY: np.zeros(4)}
    second = source()
    assert second is not None
    np.testing.assert_allclose(second.qpos, np.arange(7.0))  # NaN joints: the last pose stays
    assert second.ee_quat_xyzw is None
    observation = {JOINTS: np.arange(3.0)}  # too few joints
    third = source()
    assert third is not None
    np.testing.assert_allclose(third.qpos, np.arange(7.0))
    assert arm_source(lambda: {}, lambda: None, JOINTS, nq=0, n_joints=6)().qpos.shape == (0,)  # type: ignore[union-attr]


def test_fence_decor_is_validated_and_drawn_as_twelve_edges() -> None:
    edges = box_segments((0, 0, 0), (1, 2, 3))
    assert edges.shape == (12, 2, 3)
    lengths = sorted(np.round(np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1), 9))
    assert lengths == [1.0] * 4 + [2.0] * 4 + [3.0] * 4
    with pytest.raises(ValueError, match="min < max"):
        SceneDecor(fence_min_m=(0, 0, 0), fence_max_m=(1, 0, 1))
    with pytest.raises(ValueError, match="both"):
        SceneDecor(fence_min_m=(0, 0, 0))
