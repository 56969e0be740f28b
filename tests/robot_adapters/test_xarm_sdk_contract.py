"""The SDK fake against the installed ``xarm-python-sdk``: the same methods with compatible
signatures, the same replies on a link that is down, every call the adapter makes accepted by
the real ``XArmAPI``'s signature, and the real SDK's failure to connect turned into one fault.

None of this needs an arm: ``XArmAPI(ip, do_not_open=True)`` answers every call from its own
connection check while it is not connected.
"""

from __future__ import annotations

import inspect
import math
from typing import Any

import numpy as np
import pytest

pytest.importorskip("xarm")  # the optional ``xarm`` extra

from xarm.core.config.x_code import ControllerError
from xarm.core.config.x_config import XCONF
from xarm.wrapper import XArmAPI
from xarm.x3.code import APIState

from robot_adapters import AdapterFault
from robot_adapters.xarm import XArmAdapter, XArmConfig
from robot_adapters.xarm_sdk_fake import (
    FENCE_ERROR,
    HAS_ERROR,
    NOT_CONNECTED,
    STATE_NOT_READY,
    FakeArmFactory,
    FakeXArmAPI,
)
from robot_adapters.xarm_state import probe_arm

FAKE_ONLY = {
    "raise_error",
    "raise_warn",
    "press_estop_button",
    "release_estop_button",
    "drop_connection",
    "restore_connection",
    "inject_reply_code",
    "advance",
    "call_names",
    "calls_named",
    "position_mm",
    "rpy_rad",
}
SDK_METHODS = sorted(
    name
    for name, member in inspect.getmembers(FakeXArmAPI)
    if not name.startswith("_") and callable(member) and name not in FAKE_ONLY
)
# (method, args, kwargs) as the adapter and the probe call them; emergency_stop is left out
# (on a link that is down the real one retries set_state(4) for 3 s).
CALLS: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = [
    ("get_position", (), {"is_radian": True}),
    ("get_servo_angle", (), {"is_radian": True}),
    ("get_gripper_position", (), {}),
    ("get_err_warn_code", (), {}),
    ("get_state", (), {}),
    ("get_version", (), {}),
    ("get_reduced_states", (), {"is_radian": True}),
    ("set_fence_mode", (True,), {}),
    ("set_mode", (5,), {}),
    ("set_state", (0,), {}),
    ("motion_enable", (), {"enable": True}),
    ("clean_error", (), {}),
    ("clean_warn", (), {}),
    ("vc_set_cartesian_velocity", ([0.0] * 6,), {"is_radian": True, "is_tool_coord": False, "duration": 0.1}),
    ("set_reduced_tcp_boundary", ([680, 120, 380, -380, 530, -10],), {}),
    ("set_reduced_max_tcp_speed", (200.0,), {}),
    ("set_reduced_mode", (True,), {}),
    ("set_gripper_mode", (0,), {}),
    ("set_gripper_enable", (True,), {}),
    ("set_gripper_speed", (3000.0,), {}),
    ("set_gripper_position", (850.0,), {"wait": False}),
    ("set_position", (300.0, 0.0, 200.0, math.pi, 0.0, 0.0), {"is_radian": True, "wait": True}),
]


def test_codes_are_the_sdks() -> None:
    assert NOT_CONNECTED == APIState.NOT_CONNECTED
    assert HAS_ERROR == XCONF.UxbusState.ERR_CODE and STATE_NOT_READY == XCONF.UxbusState.STATE_NOT_READY
    assert ControllerError(FENCE_ERROR).title["en"] == "Safety Boundary Limit"
    assert "Emergency Stop Button" in ControllerError(1).title["en"]


@pytest.mark.parametrize("name", SDK_METHODS)
def test_every_fake_method_is_an_sdk_method_with_compatible_parameters(name: str) -> None:
    assert hasattr(XArmAPI, name), f"XArmAPI has no {name}"
    real = inspect.signature(getattr(XArmAPI, name))
    fake = inspect.signature(getattr(FakeXArmAPI, name))
    real_takes_any = any(p.kind is p.VAR_KEYWORD for p in real.parameters.values())
    for param in fake.parameters.values():
        if param.name == "self" or param.kind in (param.VAR_KEYWORD, param.VAR_POSITIONAL):
            continue
        if param.name not in real.parameters:
            assert real_takes_any, f"{name}: the SDK has no parameter {param.name!r}"
            continue
        assert real.parameters[param.name].default == param.default, (
            f"{name}({param.name}=...) default differs"
        )
    required = [
        p.name for p in real.parameters.values() if p.default is p.empty and p.kind is p.POSITIONAL_OR_KEYWORD
    ]
    assert [p for p in required if p not in fake.parameters] == [], (
        f"{name}: the fake lacks required parameters"
    )


@pytest.mark.parametrize(("name", "args", "kwargs"), CALLS, ids=[c[0] for c in CALLS])
def test_replies_on_a_link_that_is_down_are_the_sdks(
    name: str, args: tuple[Any, ...], kwargs: dict[str, Any]
) -> None:
    real = XArmAPI("127.0.0.1", is_radian=True, do_not_open=True)
    fake = FakeXArmAPI("127.0.0.1", is_radian=True)
    assert getattr(fake, name)(*args, **kwargs) == getattr(real, name)(*args, **kwargs)


class SignatureChecked:
    """Forwards every SDK call to the fake after binding it to the real ``XArmAPI``'s signature."""

    def __init__(self, fake: FakeXArmAPI) -> None:
        self.fake = fake
        self.checked: set[str] = set()

    def __getattr__(self, name: str) -> Any:
        target = getattr(self.fake, name)
        if not callable(target):
            assert isinstance(getattr(XArmAPI, name, None), property), f"XArmAPI has no property {name}"
            return target

        def call(*args: Any, **kwargs: Any) -> Any:
            inspect.signature(getattr(XArmAPI, name)).bind(None, *args, **kwargs)  # TypeError if refused
            self.checked.add(name)
            return target(*args, **kwargs)

        return call


def test_every_call_of_the_adapter_and_the_probe_binds_to_the_sdk() -> None:
    proxies: list[SignatureChecked] = []
    factory = FakeArmFactory(is_radian=True)

    def checked_factory(ip: str) -> SignatureChecked:
        proxies.append(SignatureChecked(factory(ip)))
        return proxies[-1]

    home = (350.0, 0.0, 220.0, math.pi, 0.0, 0.0)
    config = XArmConfig(ip="192.168.1.210", home_pose_mm_rad=home, api_factory=checked_factory)
    probe_arm(config)
    adapter = XArmAdapter(config)
    with adapter:
        adapter.reset()
        adapter.command(np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.2, 1.0]))
        adapter.observe()
        adapter.controller_safety()
        adapter.emergency_stop()
    used = set().union(*(p.checked for p in proxies))
    assert used >= {"vc_set_cartesian_velocity", "set_position", "set_gripper_position", "emergency_stop"}
    assert used >= {"set_reduced_tcp_boundary", "set_fence_mode", "get_reduced_states", "get_err_warn_code"}


def test_the_real_sdk_failing_to_connect_is_one_fault() -> None:
    """The real XArmAPI against a port nothing listens on (the control port 502 on loopback)."""
    adapter = XArmAdapter(XArmConfig(ip="127.0.0.1"))
    with pytest.raises(
        AdapterFault, match=r"^cannot connect to the xArm at 127\.0\.0\.1: connect socket failed$"
    ):
        adapter.connect()
    with pytest.raises(AdapterFault, match="cannot connect"):
        probe_arm(XArmConfig(ip="127.0.0.1"))
