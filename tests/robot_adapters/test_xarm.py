"""XArmAdapter against the fake SDK boundary: calls, units, safety, faults, reconnect, gripper."""

from __future__ import annotations

import math
import threading

import numpy as np
import numpy.typing as npt
import pytest

from robot_adapters import AdapterFault, NotConnected
from robot_adapters.xarm import XArmAdapter, XArmConfig, rpy_to_quat
from robot_adapters.xarm_sdk_fake import FENCE_ERROR, FakeXArmAPI, ManualClock

TICK_S = 1.0 / 30.0


class FakeFactory:
    """An ``api_factory`` that builds fakes on one manual clock and keeps every one it made."""

    def __init__(self, **fake_kwargs: object) -> None:
        self.clock = ManualClock()
        self.made: list[FakeXArmAPI] = []
        self.fake_kwargs = fake_kwargs

    def __call__(self, ip: str) -> FakeXArmAPI:
        api = FakeXArmAPI(ip, clock=self.clock, **self.fake_kwargs)  # type: ignore[arg-type]
        self.made.append(api)
        return api

    @property
    def api(self) -> FakeXArmAPI:
        return self.made[-1]


def _adapter(**config: object) -> tuple[XArmAdapter, FakeFactory]:
    factory = FakeFactory(dof=int(config.get("dof", 7)))  # type: ignore[call-overload]
    adapter = XArmAdapter(XArmConfig(ip="10.0.0.7", api_factory=factory, **config))  # type: ignore[arg-type]
    return adapter, factory


def _action(*values: float) -> npt.NDArray[np.float64]:
    out = np.zeros(7)
    out[: len(values)] = values
    out[6] = -1.0 if len(values) < 7 else values[6]
    return out


def _last_velocity_call(api: FakeXArmAPI):  # type: ignore[no-untyped-def]
    return api.calls_named("vc_set_cartesian_velocity")[-1]


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="ip"):
        XArmConfig(ip="")
    with pytest.raises(ValueError, match="dof"):
        XArmConfig(ip="x", dof=4)
    with pytest.raises(ValueError, match="command_duration_s"):
        XArmConfig(ip="x", command_duration_s=0.01)  # shorter than a 30 Hz tick: stutter
    with pytest.raises(ValueError, match="reduced_max_tcp_speed_mm_s"):
        XArmConfig(ip="x", max_linear_mm_s=200.0, reduced_max_tcp_speed_mm_s=250.0)
    with pytest.raises(ValueError, match="workspace"):
        XArmConfig(ip="x", workspace_min_m=(0.5, 0, 0), workspace_max_m=(0.4, 1, 1))


def test_no_io_before_connect() -> None:
    adapter, factory = _adapter()
    assert factory.made == []
    with pytest.raises(NotConnected):
        adapter.command(_action())
    with pytest.raises(NotConnected):
        adapter.reset()


def test_connect_issues_setup_calls_in_order() -> None:
    adapter, factory = _adapter()
    adapter.connect()
    api = factory.api
    names = api.call_names()
    expected = [
        "connect",
        "register_error_warn_changed_callback",
        "register_connect_changed_callback",
        "clean_error",
        "clean_warn",
        "motion_enable",
        "set_reduced_tcp_boundary",
        "set_fence_mode",
        "set_reduced_max_tcp_speed",
        "set_reduced_mode",
        "set_gripper_mode",
        "set_gripper_enable",
        "set_gripper_speed",
        "set_mode",
        "set_state",
    ]
    assert names == expected
    assert api.calls_named("set_mode")[-1].args == (5,)
    assert api.calls_named("set_state")[-1].args == (0,)
    assert api.mode == 5 and api.state == 0 and api.fence_on and api.reduced_on
    # Box (0.15..0.65, -0.35..0.35, 0.02..0.50) m + 0.03 m margin, in the SDK's max/min order.
    assert api.calls_named("set_reduced_tcp_boundary")[0].args == ([680, 120, 380, -380, 530, -10],)
    assert api.reduced_max_tcp_speed_mm_s == 200.0
    adapter.connect()  # connected and healthy: nothing new happens
    assert len(factory.made) == 1 and api.call_names() == expected


def test_normalised_one_is_max_mm_s_and_rotation_in_rad_s() -> None:
    adapter, factory = _adapter(max_linear_mm_s=80.0, max_angular_rad_s=0.4)
    with adapter:
        adapter.reset()
        sent = adapter.command(_action(1.0, -0.5, 0.0, 0.0, 0.0, 1.0))
        assert not sent.clamped and not sent.refused
        call = _last_velocity_call(factory.api)
        np.testing.assert_allclose(call.args[0], [80.0, -40.0, 0.0, 0.0, 0.0, 0.4])
        assert call.kwargs["is_radian"] is True  # the fake, like the SDK, defaults to degrees
        assert call.kwargs["is_tool_coord"] is False
        assert adapter.spec.scaling.max_linear_m_s == pytest.approx(0.08)
        assert adapter.spec.scaling.max_angular_rad_s == pytest.approx(0.4)


def test_integrated_motion_matches_scaling() -> None:
    adapter, factory = _adapter(max_linear_mm_s=100.0, max_angular_rad_s=0.5)
    with adapter:
        start = adapter.reset()
        for _ in range(15):
            adapter.command(_action(1.0, 0.0, 0.0, 0.0, 0.0, 1.0))
            factory.api.advance(TICK_S)
        obs = adapter.observe()
        np.testing.assert_allclose(obs["robot0_eef_pos"] - start["robot0_eef_pos"], [0.05, 0, 0], atol=1e-9)
        assert factory.api.rpy_rad[2] == pytest.approx(0.25)  # 0.5 s at 0.5 rad/s about z
        np.testing.assert_allclose(obs["robot0_eef_quat"], rpy_to_quat(*factory.api.rpy_rad), atol=1e-9)


def test_duration_is_passed_and_the_arm_stops_by_itself() -> None:
    adapter, factory = _adapter(command_duration_s=0.1)
    with adapter:
        adapter.reset()
        adapter.command(_action(0.0, 1.0))
        assert _last_velocity_call(factory.api).kwargs["duration"] == 0.1
        before = factory.api.position_mm
        factory.api.advance(1.0)  # the loop died: no more commands
        moved_mm = factory.api.position_mm - before
        np.testing.assert_allclose(moved_mm, [0.0, 10.0, 0.0], atol=1e-9)  # 0.1 s at 100 mm/s, then stop


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_commands_are_refused_and_hold(bad: float) -> None:
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        adapter.command(_action(0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))
        n_gripper = len(factory.api.calls_named("set_gripper_position"))
        sent = adapter.command(_action(0.5, bad, 0.0))
        assert sent.refused
        assert _last_velocity_call(factory.api).args[0] == [0.0] * 6
        assert sent.action[6] == 1.0  # the gripper keeps its last command
        assert len(factory.api.calls_named("set_gripper_position")) == n_gripper
        for call in factory.api.calls_named("vc_set_cartesian_velocity"):
            assert all(math.isfinite(v) for v in call.args[0])


def test_out_of_range_is_clipped_before_sending() -> None:
    adapter, factory = _adapter(max_linear_mm_s=100.0, max_angular_rad_s=0.5)
    with adapter:
        adapter.reset()
        sent = adapter.command(np.array([7.0, -3.0, 0.2, 0.0, 2.0, 0.0, 5.0]))
        assert sent.clamped and not sent.refused
        np.testing.assert_allclose(sent.action, [1.0, -1.0, 0.2, 0.0, 1.0, 0.0, 1.0])
        np.testing.assert_allclose(_last_velocity_call(factory.api).args[0], [100, -100, 20, 0, 0.5, 0])
        assert factory.api.calls_named("set_gripper_position")[-1].args == (0.0,)  # +1: closed


def test_workspace_box_zeroes_motion_out_of_the_box() -> None:
    adapter, factory = _adapter(workspace_max_m=(0.40, 0.35, 0.50))  # the fake starts at x = 0.40 m
    with adapter:
        adapter.reset()
        sent = adapter.command(_action(1.0, 0.0, -1.0))
        assert sent.clamped and "workspace" in sent.reason
        assert sent.action[0] == 0.0 and sent.action[2] == -1.0
        assert _last_velocity_call(factory.api).args[0][0] == 0.0
        for _ in range(90):  # 0.23 m down at 100 mm/s takes 69 ticks; stops at z_min = 0.02 m
            adapter.command(_action(0.0, 0.0, -1.0))
            factory.api.advance(TICK_S)
        assert adapter.observe()["robot0_eef_pos"][2] == pytest.approx(0.02, abs=1e-9)
        assert adapter.fault is None


def test_controller_error_holds_and_refuses_until_reset() -> None:
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        adapter.command(_action(1.0))
        api = factory.api
        api.raise_error(22)  # e.g. a self-collision error from the report thread
        assert "error 22" in str(adapter.fault)
        assert _last_velocity_call(api).args[0] == [0.0] * 6  # the callback held the robot
        n_calls = len(api.calls_named("vc_set_cartesian_velocity"))
        with pytest.raises(AdapterFault, match="error 22"):
            adapter.command(_action(1.0))
        assert all(c.args[0] == [0.0] * 6 for c in api.calls_named("vc_set_cartesian_velocity")[n_calls:])
        adapter.reset()
        assert adapter.fault is None and api.error_code == 0 and api.state == 0 and api.mode == 5
        adapter.command(_action(1.0))
        assert _last_velocity_call(api).args[0][0] == 100.0


def test_error_from_the_report_thread_stops_a_running_loop() -> None:
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        reporter = threading.Thread(target=factory.api.raise_error, args=(31,))
        n_ok = 0
        for tick in range(200):
            if tick == 50:
                reporter.start()
                reporter.join()
            try:
                adapter.command(_action(0.2))
                n_ok += 1
            except AdapterFault:
                pass
        assert n_ok == 50
        assert _last_velocity_call(factory.api).args[0] == [0.0] * 6


def test_warning_faults_when_configured() -> None:
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        factory.api.raise_warn(11)
        with pytest.raises(AdapterFault, match="warning 11"):
            adapter.command(_action())
    lenient, factory = _adapter(fault_on_warn=False)
    with lenient:
        lenient.reset()
        factory.api.raise_warn(11)
        lenient.command(_action(0.1))
        assert lenient.fault is None


def test_controller_fence_is_the_backstop() -> None:
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        api = factory.api
        api.set_state(0)
        api.vc_set_cartesian_velocity([0, 0, 300.0, 0, 0, 0], is_radian=True, duration=2.0)  # not via us
        api.advance(0.5)
        assert api.position_mm[2] == pytest.approx(350.0)  # reduced mode caps 300 mm/s at 200 mm/s
        assert adapter.fault is None
        api.advance(1.5)
        assert api.position_mm[2] == pytest.approx(530.0)  # stopped at the fence's z_max
        with pytest.raises(AdapterFault, match=f"error {FENCE_ERROR}"):
            adapter.command(_action())


def test_a_rejected_velocity_command_is_a_fault() -> None:
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        factory.api.set_state(4)  # someone stopped the arm from the pendant
        with pytest.raises(AdapterFault, match="vc_set_cartesian_velocity returned code 9"):
            adapter.command(_action(1.0))
        with pytest.raises(AdapterFault, match="code 9"):
            adapter.command(_action(1.0))  # stays faulted
        adapter.reset()
        assert adapter.command(_action(1.0)).action[0] == 1.0


def test_emergency_stop_refuses_until_reset() -> None:
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        adapter.command(_action(1.0))
        adapter.emergency_stop()
        api = factory.api
        assert api.call_names()[-1] == "emergency_stop" and api.state == 4
        before = api.position_mm
        api.advance(0.5)
        np.testing.assert_array_equal(api.position_mm, before)
        with pytest.raises(AdapterFault, match="emergency stop"):
            adapter.command(_action(1.0))
        assert adapter.estopped
        adapter.reset()
        assert not adapter.estopped
        adapter.command(_action(1.0))
        assert api.state == 1


def test_reconnect_after_lost_connection() -> None:
    adapter, factory = _adapter()
    adapter.connect()
    adapter.reset()
    factory.api.drop_connection()
    assert not adapter.connected
    with pytest.raises(AdapterFault, match="connection"):
        adapter.command(_action(1.0))
    adapter.connect()  # a fresh SDK object, configured from scratch
    assert len(factory.made) == 2 and factory.made[0].call_names()[-1] == "disconnect"
    assert factory.api.mode == 5 and factory.api.fence_on
    adapter.command(_action(1.0))
    assert _last_velocity_call(factory.api).args[0][0] == 100.0
    adapter.close()
    assert not factory.api.connected


def test_automatic_reconnect() -> None:
    adapter, factory = _adapter(reconnect_attempts=2, reconnect_delay_s=0.0)
    with adapter:
        adapter.reset()
        factory.api.drop_connection()
        with pytest.raises(AdapterFault, match="reconnected on attempt 1"):
            adapter.command(_action(1.0))  # fail closed for the tick that found the link gone
        assert len(factory.made) == 2 and adapter.connected
        adapter.command(_action(1.0))
        assert _last_velocity_call(factory.api).args[0][0] == 100.0


def test_connect_failure_is_a_fault() -> None:
    factory = FakeFactory(connect_ok=False)
    adapter = XArmAdapter(XArmConfig(ip="10.0.0.9", api_factory=factory))
    with pytest.raises(AdapterFault, match=r"10\.0\.0\.9"):
        adapter.connect()


def test_gripper_mapping_and_deadband() -> None:
    adapter, factory = _adapter(gripper_deadband=0.05)
    with adapter:
        adapter.reset()
        api = factory.api
        for g in (-1.0, -0.99, 0.0, 0.02, 1.0, 1.0):
            adapter.command(_action(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, g))
        sent = [c.args[0] for c in api.calls_named("set_gripper_position")]
        assert sent == [850.0, 425.0, 0.0]  # -1 open, 0 half, +1 closed; small changes not resent
        assert all(c.kwargs["wait"] is False for c in api.calls_named("set_gripper_position"))
        np.testing.assert_allclose(adapter.observe()["robot0_gripper_qpos"], [0.0, 0.0])
        adapter.command(_action(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0))
        np.testing.assert_allclose(adapter.observe()["robot0_gripper_qpos"], [0.0425, -0.0425])


@pytest.mark.parametrize("dof", [6, 7])
def test_observation_units_and_shapes(dof: int) -> None:
    adapter, factory = _adapter(dof=dof)
    with adapter:
        obs = adapter.reset(seed=4)
        assert {k: v.shape for k, v in obs.items()} == adapter.spec.observation_shapes
        assert adapter.spec.name == f"xarm{dof}"
        np.testing.assert_allclose(obs["robot0_eef_pos"], [0.4, 0.0, 0.25])  # mm -> m
        np.testing.assert_allclose(np.abs(obs["robot0_eef_quat"]), [1.0, 0.0, 0.0, 0.0], atol=1e-9)
        _, joints = factory.api.get_servo_angle(is_radian=True)
        np.testing.assert_allclose(obs["robot0_joint_pos"], joints[:dof])  # rad, first dof of 7
        assert factory.api.calls_named("get_servo_angle")[0].kwargs["is_radian"] is True


def test_rpy_to_quat_matches_rotation_order() -> None:
    from robot_adapters.rotations import axis_angle_to_quat, quat_multiply

    roll, pitch, yaw = 0.3, -0.7, 1.1
    expected = quat_multiply(
        axis_angle_to_quat(np.array([0, 0, yaw])),
        quat_multiply(
            axis_angle_to_quat(np.array([0, pitch, 0])), axis_angle_to_quat(np.array([roll, 0, 0]))
        ),
    )
    np.testing.assert_allclose(rpy_to_quat(roll, pitch, yaw), expected, atol=1e-12)


def test_progress_is_labelled_by_staff() -> None:
    adapter, _ = _adapter(n_subtasks=3)
    with adapter:
        adapter.reset()
        assert adapter.progress().highest_subtask == 0 and not adapter.progress().success
        adapter.label_progress(success=False, highest_subtask=2)
        assert adapter.progress().highest_subtask == 2
        with pytest.raises(ValueError, match=r"\[0, 3\]"):
            adapter.label_progress(success=True, highest_subtask=4)
        adapter.reset()
        assert adapter.progress().highest_subtask == 0


def test_home_pose_is_reached_at_reset() -> None:
    adapter, factory = _adapter(home_pose_mm_rad=(300.0, 50.0, 200.0, math.pi, 0.0, 0.0))
    with adapter:
        obs = adapter.reset()
        np.testing.assert_allclose(obs["robot0_eef_pos"], [0.3, 0.05, 0.2])
        assert factory.api.mode == 5
        assert factory.api.calls_named("set_position")[0].kwargs["is_radian"] is True


def test_close_holds_and_disconnects() -> None:
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        adapter.command(_action(1.0))
    api = factory.api
    names = api.call_names()
    assert names[-1] == "disconnect" and not api.connected
    assert _last_velocity_call(api).args[0] == [0.0] * 6


@pytest.mark.hardware
def test_real_arm_zero_velocity_and_hold(xarm_ip: str) -> None:
    """Connects to the arm at ``--xarm-ip``/``$BLENDAGGER_XARM_IP``; sends zero velocity only."""
    zero = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
    with XArmAdapter(XArmConfig(ip=xarm_ip, has_gripper=False)) as adapter:
        obs = adapter.reset()
        assert obs["robot0_eef_pos"].shape == (3,)
        sent = adapter.command(zero)
        np.testing.assert_array_equal(sent.action, zero)
        adapter.hold()
        assert adapter.fault is None
