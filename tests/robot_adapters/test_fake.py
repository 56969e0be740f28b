"""FakeAdapter: kinematics, determinism, recording, latency and faults."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from robot_adapters import AdapterFault, NotConnected
from robot_adapters.fake import FINGER_OPEN_M, FakeAdapter, FakeConfig


def _go_to_goal(adapter: FakeAdapter, max_ticks: int = 300) -> int:
    for tick in range(max_ticks):
        obs = adapter.observe()
        error = obs["object-state"][3:]
        near = np.linalg.norm(error) < 0.01
        action = np.zeros(7)
        action[:3] = np.clip(error * 20.0, -1, 1)
        action[6] = 1.0 if near else -1.0
        adapter.command(action)
        if adapter.progress().success:
            return tick
    return -1


def test_needs_connect() -> None:
    adapter = FakeAdapter()
    with pytest.raises(NotConnected):
        adapter.reset(0)


def test_spec_matches_observation() -> None:
    with FakeAdapter() as adapter:
        obs = adapter.reset(seed=3)
        assert {k: v.shape for k, v in obs.items()} == adapter.spec.observation_shapes
        assert adapter.spec.scaling.control_rate_hz == 30.0


def test_reset_is_deterministic_by_seed() -> None:
    with FakeAdapter() as a, FakeAdapter() as b:
        for seed in (0, 1, 7):
            oa, ob = a.reset(seed), b.reset(seed)
            for key in oa:
                np.testing.assert_array_equal(oa[key], ob[key])
        assert not np.array_equal(a.reset(1)["object-state"], a.reset(2)["object-state"])


def test_integrates_clamped_velocity() -> None:
    config = FakeConfig(max_linear_m_s=0.3, control_rate_hz=30.0, start_noise_m=0.0)
    with FakeAdapter(config) as adapter:
        start = adapter.reset(0)["robot0_eef_pos"]
        for _ in range(10):
            sent = adapter.command(np.array([5.0, 0.0, -0.5, 0.0, 0.0, 0.0, -1.0]))
        assert sent.clamped
        moved = adapter.observe()["robot0_eef_pos"] - start
        np.testing.assert_allclose(moved, [0.1, 0.0, -0.05], atol=1e-12)  # 10 ticks * 0.01 m
        assert len(adapter.sent) == len(adapter.requested) == 10
        assert adapter.requested[0][0] == 5.0 and adapter.sent[0].action[0] == 1.0


def test_rotation_integrates_about_world_axis() -> None:
    with FakeAdapter(FakeConfig(max_angular_rad_s=np.pi / 2, control_rate_hz=10.0)) as adapter:
        q0 = adapter.reset(0)["robot0_eef_quat"]
        for _ in range(10):  # 1 s at pi/2 rad/s about z
            adapter.command(np.array([0, 0, 0, 0, 0, 1.0, -1]))
        q1 = adapter.observe()["robot0_eef_quat"]
        angle = 2 * np.arccos(min(1.0, abs(float(np.dot(q0, q1)))))
        assert angle == pytest.approx(np.pi / 2, abs=1e-9)
        joints = adapter.observe()["robot0_joint_pos"]
        assert joints.shape == (7,) and np.isfinite(joints).all()


def test_workspace_box_holds() -> None:
    config = FakeConfig(start_noise_m=0.0)
    with FakeAdapter(config) as adapter:
        adapter.reset(0)
        for _ in range(200):
            adapter.command(np.array([0, 0, 1.0, 0, 0, 0, -1]))
        z = adapter.observe()["robot0_eef_pos"][2]
        assert z == pytest.approx(config.workspace_max_m[2])


def test_nan_holds_robot() -> None:
    with FakeAdapter() as adapter:
        before = adapter.reset(0)["robot0_eef_pos"]
        sent = adapter.command(np.array([np.nan, 0, 0, 0, 0, 0, 0]))
        assert sent.refused
        np.testing.assert_array_equal(adapter.observe()["robot0_eef_pos"], before)


def test_gripper_moves_at_finite_speed() -> None:
    with FakeAdapter(FakeConfig(gripper_speed_m_s=0.03)) as adapter:
        adapter.reset(0)
        adapter.command(np.array([0, 0, 0, 0, 0, 0, 1.0]))
        finger = adapter.observe()["robot0_gripper_qpos"][0]
        assert finger == pytest.approx(FINGER_OPEN_M - 0.001)


def test_task_progress_reach_then_grasp() -> None:
    with FakeAdapter() as adapter:
        adapter.reset(5)
        assert adapter.progress().highest_subtask == 0
        assert _go_to_goal(adapter) > 0
        assert adapter.progress().success and adapter.progress().highest_subtask == 2


def test_fault_on_nth_call_and_on_demand() -> None:
    with FakeAdapter(FakeConfig(fault_on_call=3)) as adapter:
        adapter.reset(0)
        adapter.command(np.zeros(7))
        adapter.command(np.zeros(7))
        with pytest.raises(AdapterFault, match="call 3"):
            adapter.command(np.zeros(7))
        with pytest.raises(AdapterFault):  # stays faulted
            adapter.command(np.zeros(7))
        assert len(adapter.sent) == 2
        adapter.reset(0)
        adapter.command(np.zeros(7))
        adapter.inject_fault("cable pulled")
        with pytest.raises(AdapterFault, match="cable"):
            adapter.command(np.zeros(7))
        adapter.clear_fault()
        adapter.command(np.zeros(7))
        adapter.emergency_stop()
        with pytest.raises(AdapterFault, match="emergency"):
            adapter.command(np.zeros(7))


def test_latency_is_injected() -> None:
    with FakeAdapter(FakeConfig(command_latency_s=0.02, observe_latency_s=0.01)) as adapter:
        adapter.reset(0)
        t0 = time.monotonic()
        adapter.command(np.zeros(7))
        adapter.observe()
        assert time.monotonic() - t0 >= 0.03


def test_thread_safe_commands() -> None:
    with FakeAdapter() as adapter:
        adapter.reset(0)

        def worker() -> None:
            for _ in range(50):
                adapter.command(np.array([0.1, 0, 0, 0, 0, 0, -1]))
                adapter.observe()

        threads = [threading.Thread(target=worker) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert adapter.n_command_calls == 200 == len(adapter.sent)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="positive"):
        FakeConfig(control_rate_hz=0)
    with pytest.raises(ValueError, match="fault_on_call"):
        FakeConfig(fault_on_call=0)
    with pytest.raises(ValueError, match="home"):
        FakeConfig(home_position_m=(5.0, 0.0, 1.0))
