"""XArmAdapter against the fake SDK boundary: calls, units, safety, faults, reconnect, gripper.

The arm itself is exercised by ``tests/hardware/`` (``pytest -m hardware --station FILE``); the
fake's fidelity to the installed SDK by ``test_xarm_sdk_contract.py``.
"""

from __future__ import annotations

import math
import threading

import numpy as np
import numpy.typing as npt
import pytest

from robot_adapters import AdapterFault, NotConnected
from robot_adapters.xarm import XArmAdapter, XArmConfig, rpy_to_quat
from robot_adapters.xarm_sdk_fake import FENCE_ERROR, READY, FakeArmFactory, FakeXArmAPI, ManualClock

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


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"ip": ""}, r"^ip must be the control box's IPv4 address"),
        ({"ip": "xarm.lab"}, r"^ip must be .* serial port"),
        ({"dof": 5}, r"^dof 5 \(xArm5\) is not supported"),
        ({"dof": 4}, r"^dof must be 6 \(xArm6\) or 7 \(xArm7\), got 4"),
        ({"control_rate_hz": float("nan")}, r"^control_rate_hz must be a positive finite number"),
        ({"max_linear_mm_s": -1.0}, r"^max_linear_mm_s must be a positive"),
        ({"max_angular_rad_s": 2.0}, r"^max_angular_rad_s must be <= 1.0"),
        ({"command_duration_s": 0.01}, r"^command_duration_s must be at least one control tick"),
        ({"max_linear_mm_s": 200.0, "reduced_max_tcp_speed_mm_s": 250.0}, r"^reduced_max_tcp_speed_mm_s"),
        ({"max_linear_mm_s": 150.0, "reduced_max_tcp_speed_mm_s": 120.0}, r"^reduced_max_tcp_speed_mm_s"),
        (
            {"workspace_min_m": (0.5, 0.0, 0.0), "workspace_max_m": (0.4, 1.0, 1.0)},
            r"^workspace_min_m .* below",
        ),
        ({"workspace_max_m": (650.0, 350.0, 500.0)}, r"^workspace_max_m .* \(metres, not millimetres\)"),
        ({"fence_margin_m": 0.5}, r"^fence_margin_m must be in \[0, 0.1\]"),
        ({"max_axis": (1.0, 1.0, 1.0)}, r"^max_axis needs 6 values"),
        ({"gripper_open_pos": 900.0}, r"^gripper_open_pos must be in \[-10, 850\]"),
        ({"gripper_open_pos": 0.0}, r"^gripper_open_pos must differ"),
        ({"gripper_speed_rpm": 0.0}, r"^gripper_speed_rpm must be in \[1, 5000\]"),
        (
            {"home_pose_mm_rad": (900.0, 0.0, 200.0, 3.14, 0.0, 0.0)},
            r"^home_pose_mm_rad .* inside the workspace",
        ),
        ({"home_pose_mm_rad": (300.0, 0.0)}, r"^home_pose_mm_rad needs 6 finite values"),
        ({"reconnect_attempts": -1}, r"^reconnect_attempts must be in \[0, 10\]"),
        ({"n_subtasks": 0}, r"^n_subtasks must be >= 1"),
    ],
)
def test_config_is_validated(fields: dict[str, object], message: str) -> None:
    kwargs: dict[str, object] = {"ip": "10.0.0.7", **fields}
    with pytest.raises(ValueError, match=message):
        XArmConfig(**kwargs)  # type: ignore[arg-type]


def test_config_accepts_the_paper_arm_and_an_xarm7() -> None:
    six = XArmConfig(ip="192.168.1.210", dof=6, has_gripper=True, max_linear_mm_s=80.0)
    assert six.fence_boundary_mm == [680, 120, 380, -380, 530, -10]
    assert XArmConfig(ip="localhost", dof=7).dof == 7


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
        "get_err_warn_code",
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
    assert api.mode == 5 and api.state == READY and api.arm.fence_on and api.arm.reduced_on
    # Box (0.15..0.65, -0.35..0.35, 0.02..0.50) m + 0.03 m margin, in the SDK's max/min order.
    assert api.calls_named("set_reduced_tcp_boundary")[0].args == ([680, 120, 380, -380, 530, -10],)
    assert api.arm.reduced_max_tcp_speed_mm_s == 200.0
    adapter.connect()  # connected and healthy: nothing new happens
    assert len(factory.made) == 1 and api.call_names() == expected


def test_normalised_one_is_max_mm_s_and_rotation_in_rad_s() -> None:
    adapter, factory = _adapter(max_linear_mm_s=80.0, max_angular_rad_s=0.4)
    with adapter:
        adapter.reset()
        sent = adapter.command(_action(0.8, -0.5, 0.0, 0.0, 0.0, 1.0))
        assert not sent.clamped and not sent.refused
        call = _last_velocity_call(factory.api)
        np.testing.assert_allclose(call.args[0], [64.0, -40.0, 0.0, 0.0, 0.0, 0.4])
        assert call.kwargs["is_radian"] is True  # the fake, like the SDK, defaults to degrees
        assert call.kwargs["is_tool_coord"] is False
        assert adapter.spec.scaling.max_linear_m_s == pytest.approx(0.08)
        assert adapter.spec.scaling.max_angular_rad_s == pytest.approx(0.4)


def test_speed_caps_bound_the_norms_not_only_each_axis() -> None:
    adapter, factory = _adapter(max_linear_mm_s=100.0, max_angular_rad_s=0.5)
    with adapter:
        adapter.reset()
        sent = adapter.command(_action(1.0, 1.0, 1.0, 1.0, -1.0, 1.0))  # diagonal: 173 mm/s if per axis
        assert sent.clamped and sent.reason == "speed"
        twist = np.asarray(_last_velocity_call(factory.api).args[0])
        assert np.linalg.norm(twist[:3]) == pytest.approx(100.0)
        assert np.linalg.norm(twist[3:]) == pytest.approx(0.5)
        np.testing.assert_allclose(
            twist[:3] / np.linalg.norm(twist[:3]), np.ones(3) / math.sqrt(3)
        )  # direction kept
        start = factory.api.position_mm
        for _ in range(30):
            adapter.command(_action(1.0, 1.0, 1.0))
            factory.api.advance(TICK_S)
        assert np.linalg.norm(factory.api.position_mm - start) == pytest.approx(100.0, rel=1e-6)  # 1 s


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
        assert sent.clamped and not sent.refused and sent.reason == "range,speed"
        linear = np.array([1.0, -1.0, 0.2]) / math.sqrt(2.04)  # clipped to [-1, 1], then norm 1
        np.testing.assert_allclose(sent.action, [*linear, 0.0, 1.0, 0.0, 1.0])
        np.testing.assert_allclose(_last_velocity_call(factory.api).args[0], [*(100 * linear), 0, 0.5, 0])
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
        assert adapter.fault is None and api.error_code == 0 and api.state == READY and api.mode == 5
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
    assert factory.api.mode == 5 and factory.api.arm.fence_on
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


def test_connect_refuses_an_arm_with_other_joints() -> None:
    factory = FakeFactory(dof=6)
    adapter = XArmAdapter(XArmConfig(ip="10.0.0.7", dof=7, api_factory=factory))
    with pytest.raises(AdapterFault, match=r"has 6 joints but xarm\.dof is 7; set xarm\.dof = 6"):
        adapter.connect()
    assert not factory.api.connected and "motion_enable" not in factory.api.call_names()


def test_reset_reconnects_after_a_lost_link() -> None:
    """Starting an episode is the manual reconnect: reset() tries once even with no automatic reconnects."""
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        factory.api.drop_connection()
        with pytest.raises(AdapterFault, match="connection is lost"):
            adapter.observe()
        obs = adapter.reset()
        assert len(factory.made) == 2 and adapter.connected and adapter.fault is None
        assert obs["robot0_eef_pos"].shape == (3,)
        adapter.command(_action(1.0))
        assert _last_velocity_call(factory.api).args[0][0] == 100.0


def test_reset_after_an_automatic_reconnect_continues() -> None:
    adapter, factory = _adapter(reconnect_attempts=2, reconnect_delay_s=0.0)
    with adapter:
        adapter.reset()
        factory.api.drop_connection()
        with pytest.raises(AdapterFault, match="reconnected on attempt 1"):
            adapter.observe()
        adapter.reset()  # the link is back: nothing left to refuse
        adapter.command(_action(1.0))
        assert _last_velocity_call(factory.api).args[0][0] == 100.0


def test_reset_says_when_every_reconnect_fails() -> None:
    adapter, factory = _adapter(reconnect_attempts=3, reconnect_delay_s=0.0)
    with adapter:
        adapter.reset()
        factory.fake_kwargs["connect_ok"] = False  # the cable is out: every new SDK object fails
        factory.api.drop_connection()
        with pytest.raises(AdapterFault, match=r"3 reconnect attempt\(s\) failed: cannot connect"):
            adapter.reset()
        assert len(factory.made) == 4  # the first, then three attempts


def test_a_dropped_sdk_object_no_longer_reaches_the_adapter() -> None:
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        old = factory.api
        old.drop_connection()
        adapter.reset()
        assert "release_error_warn_changed_callback" in old.call_names()
        old.raise_error(22)  # a late report from the dead object's thread
        assert adapter.fault is None
        adapter.command(_action(0.5))


def test_estop_button_blocks_reset_until_released() -> None:
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        adapter.command(_action(1.0))
        api = factory.api
        api.press_estop_button()
        assert "error 1" in str(adapter.fault)
        with pytest.raises(AdapterFault, match="error 1"):
            adapter.command(_action(1.0))
        with pytest.raises(AdapterFault, match=r"persists after clean_error.*release the e-stop button"):
            adapter.reset()
        before = api.position_mm
        api.advance(0.5)
        np.testing.assert_array_equal(api.position_mm, before)
        api.release_estop_button()
        adapter.reset()
        assert adapter.fault is None and api.state == READY
        adapter.command(_action(1.0))
        api.advance(TICK_S)
        assert api.position_mm[0] > before[0]


def test_emergency_stop_on_a_dead_link_does_not_call_the_sdk() -> None:
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        factory.api.drop_connection()
        adapter.emergency_stop()  # the SDK would retry set_state(4) for 3 s on a dead link
        assert adapter.estopped and "emergency_stop" not in factory.api.call_names()


def test_a_reply_with_an_error_code_is_a_fault() -> None:
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        factory.api.inject_reply_code("get_position", 3)  # 3: the controller's reply timed out
        with pytest.raises(AdapterFault, match="get_position returned code 3"):
            adapter.observe()
        assert adapter.fault is not None
        with pytest.raises(AdapterFault, match="code 3"):
            adapter.command(_action(1.0))  # stays faulted, holds
        assert _last_velocity_call(factory.api).args[0] == [0.0] * 6
        adapter.reset()
        adapter.command(_action(1.0))
        factory.api.inject_reply_code("get_err_warn_code", 3)
        with pytest.raises(AdapterFault, match="get_err_warn_code returned code 3"):
            adapter.reset()  # cannot tell whether the error is cleared: refuse


def test_controller_safety_reads_back_the_fence() -> None:
    adapter, _ = _adapter(workspace_min_m=(0.2, -0.3, 0.05), fence_margin_m=0.02)
    with adapter:
        safety = adapter.controller_safety()
        assert safety.reduced_mode_on and safety.fence_on
        assert list(safety.boundary_mm) == adapter.config.fence_boundary_mm == [670, 180, 370, -320, 520, 30]
        assert safety.max_tcp_speed_mm_s == 200.0


def test_controller_codes_are_described_in_words() -> None:
    pytest.importorskip("xarm")  # the titles come from the SDK's code tables
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        factory.api.raise_error(22)
        assert adapter.fault == "xArm controller error 22 (Self-Collision Error)"


def test_a_failed_reconnect_can_be_retried_once_the_cable_is_back() -> None:
    factory = FakeArmFactory(is_radian=True)
    adapter = XArmAdapter(XArmConfig(ip="10.0.0.7", api_factory=factory))
    with adapter:
        adapter.reset()
        factory.api.drop_connection(cable_out=True)
        for _ in range(2):
            with pytest.raises(AdapterFault, match="1 reconnect attempt\\(s\\) failed: cannot connect"):
                adapter.reset()
        factory.api.restore_connection()
        adapter.reset()
        assert adapter.connected and factory.n_opened == 4
        adapter.command(_action(1.0))
        assert _last_velocity_call(factory.api).args[0][0] == 100.0


def test_a_call_that_meets_an_unreported_controller_error_names_it() -> None:
    """The SDK answers 1 ("uncleared error") to a call made after the controller stopped and
    before its report thread delivered the error: the fault says which error, as the report would."""
    adapter, factory = _adapter()
    with adapter:
        adapter.reset()
        api = factory.api
        api.release_error_warn_changed_callback(adapter._on_error_warn)  # the report never comes
        api.press_estop_button()
        worded_as_the_report = r"^xArm controller error 1\b.*; vc_set_cartesian_velocity returned code 1$"
        with pytest.raises(AdapterFault, match=worded_as_the_report):
            adapter.command(_action(1.0))
        api.inject_reply_code("vc_set_cartesian_velocity", 2)  # code 2, no warning set: bare
        api.release_estop_button()
        adapter.reset()
        with pytest.raises(AdapterFault, match=r"^xArm vc_set_cartesian_velocity returned code 2$"):
            adapter.command(_action(1.0))
