"""MujocoAdapter on robosuite: spec, seeded resets, safety, faults, simulator access."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from robot_adapters import AdapterFault, NotConnected
from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
from robot_adapters.tasks import TASKS, UnknownTask, task_def

pytest.importorskip("robosuite")


@pytest.fixture(scope="module")
def lift() -> Iterator[MujocoAdapter]:
    adapter = MujocoAdapter(MujocoConfig(task="lift"))
    adapter.connect()
    yield adapter
    adapter.close()


def test_spec_describes_scaling_and_observations(lift: MujocoAdapter) -> None:
    spec = lift.spec
    obs = lift.reset(0)
    assert {k: v.shape for k, v in obs.items()} == spec.observation_shapes
    assert spec.scaling.control_rate_hz == 30.0
    assert spec.scaling.max_linear_m_s == pytest.approx(0.25)
    assert spec.n_subtasks == 2 and spec.ee_position_key in obs and spec.joint_position_key in obs
    assert obs["robot0_joint_pos"].shape == (7,) and obs["robot0_eef_quat"].shape == (4,)


def test_spec_needs_connect() -> None:
    with pytest.raises(NotConnected):
        _ = MujocoAdapter().spec
    with pytest.raises(NotConnected):
        MujocoAdapter().observe()


@pytest.mark.parametrize("task", sorted(TASKS))
def test_every_task_resets_deterministically_by_seed(task: str) -> None:
    with MujocoAdapter(MujocoConfig(task=task)) as adapter:
        first = adapter.reset(11)
        adapter.command(np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]))  # disturb the state
        again = adapter.reset(11)
        other = adapter.reset(12)
        for key in first:
            np.testing.assert_array_equal(first[key], again[key], err_msg=f"{task}: {key}")
        assert not np.array_equal(first["object-state"], other["object-state"])
        assert not np.array_equal(first["robot0_joint_pos"], other["robot0_joint_pos"])
        assert adapter.progress().highest_subtask == 0 and not adapter.progress().success


def test_translation_moves_at_the_described_speed(lift: MujocoAdapter) -> None:
    start = lift.reset(1)["robot0_eef_pos"]
    for _ in range(30):
        sent = lift.command(np.array([0.0, 0.5, 0.0, 0.0, 0.0, 0.0, -1.0]))
    moved = lift.observe()["robot0_eef_pos"] - start
    assert not sent.clamped
    # 1 s at 0.5 -> about 0.125 m (the first ~0.1 s is the controller's rise).
    assert 0.09 < moved[1] < 0.15 and abs(moved[0]) < 0.02


def test_nan_and_out_of_range_are_never_sent_raw(lift: MujocoAdapter) -> None:
    lift.reset(2)
    before = lift.observe()["robot0_eef_pos"]
    sent = lift.command(np.array([np.nan, 0, 0, 0, 0, 0, 1.0]))
    assert sent.refused and np.all(sent.action[:6] == 0) and sent.action[6] == -1.0
    assert np.linalg.norm(lift.observe()["robot0_eef_pos"] - before) < 0.01
    sent = lift.command(np.array([4.0, -3.0, 0, 0, 0, 0, 9.0]))
    assert sent.clamped and np.all(np.abs(sent.action) <= 1.0)


def test_workspace_box_stops_the_end_effector() -> None:
    config = MujocoConfig(task="lift", workspace_min_m=(-0.45, -0.45, 0.95))
    with MujocoAdapter(config) as adapter:
        adapter.reset(3)
        for _ in range(60):
            sent = adapter.command(np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0]))
        assert "workspace" in sent.reason
        # The clamp acts on commands; the OSC arm then needs its stopping distance (~2-3 cm at
        # full speed) to come to rest, which the tolerance allows.
        assert adapter.observe()["robot0_eef_pos"][2] > 0.95 - 0.035


def test_emergency_stop_faults_until_reset(lift: MujocoAdapter) -> None:
    lift.reset(4)
    lift.emergency_stop()
    with pytest.raises(AdapterFault):
        lift.command(np.zeros(7))
    lift.reset(4)
    lift.command(np.zeros(7))


def test_model_and_data_are_exposed(lift: MujocoAdapter) -> None:
    import mujoco

    lift.reset(0)
    assert isinstance(lift.mj_model, mujoco.MjModel) and isinstance(lift.mj_data, mujoco.MjData)
    assert lift.mj_model.nbody > 5 and lift.mj_data.qpos.shape == (lift.mj_model.nq,)


def test_unknown_task_lists_choices_and_any_robosuite_env_works() -> None:
    with pytest.raises(UnknownTask, match="lift"):
        task_def("NoSuchTask")
    generic = task_def("Stack")
    assert generic.env_name == "Stack" and generic.n_subtasks == 1


def test_cameras_on_request() -> None:
    config = MujocoConfig(task="lift", cameras=("agentview",), camera_height_px=32, camera_width_px=32)
    with MujocoAdapter(config) as adapter:
        obs = adapter.reset(0)
        image = obs["agentview_image"]
        assert image.shape == (32, 32, 3) and image.dtype == np.uint8 and image.std() > 0
        assert adapter.spec.observation_shapes["agentview_image"] == (32, 32, 3)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="control_rate_hz"):
        MujocoConfig(control_rate_hz=0)
    with pytest.raises(ValueError, match="max_axis"):
        MujocoConfig(max_axis=(1.0,))
