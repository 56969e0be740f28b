"""``blendagger stations check FILE``: one observation and the fence it would set, nothing moved;
one line and exit 1 when the robot is unreachable or would not start, exit 2 for a bad file."""

from __future__ import annotations

import dataclasses
import io
from pathlib import Path

import pytest

from robot_adapters.xarm_sdk_fake import FakeArmFactory
from robot_adapters.xarm_state import READ_ONLY_CALLS
from server.cli.main import main
from server.cli.station_file import load_station_file
from server.cli.stations import check_station

ROOT = Path(__file__).resolve().parents[2]
XARM_FAKE = ROOT / "examples/stations/xarm_fake.toml"
MOTION_OR_SETUP = ("motion_enable", "set_", "vc_", "clean_", "emergency_stop")


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "station.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_check_prints_one_observation_and_the_fence_and_moves_nothing() -> None:
    setup = load_station_file(XARM_FAKE)
    assert setup.xarm is not None
    factory = FakeArmFactory(is_radian=True, dof=setup.xarm.dof)  # records every SDK call
    setup = dataclasses.replace(setup, xarm=dataclasses.replace(setup.xarm, api_factory=factory))
    out, err = io.StringIO(), io.StringIO()
    assert check_station(setup, XARM_FAKE, out, err) == 0, err.getvalue()
    text = out.getvalue()
    assert "joints:   [" in text and "tcp:      x 0.4000 y 0.0000 z 0.2500 m" in text
    assert "gripper:  opening 0.0425 m" in text
    assert "would set x 120..680, y -380..380, z -10..530 mm (box + 30 mm)" in text
    assert "set now:  x -9999..9999" in text and "fence off" in text
    assert err.getvalue() == ""
    api = factory.api
    names = api.call_names()
    assert set(names) <= READ_ONLY_CALLS, names
    assert not [n for n in names if n.startswith(MOTION_OR_SETUP)]
    assert not api.motion_enabled and not api.arm.fence_on and not api.connected


def test_check_through_the_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["stations", "check", str(XARM_FAKE)]) == 0
    captured = capsys.readouterr()
    assert captured.out.startswith(f"{XARM_FAKE}: adapter xarm_fake")
    assert "moved nothing" in captured.out and captured.err == ""


def test_an_unreachable_arm_is_one_line_and_exit_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("xarm")  # the real SDK, against a port nothing listens on
    capsys.readouterr()  # the SDK prints its version when first imported (here, by importorskip)
    path = _write(tmp_path, 'adapter = "xarm"\npolicy = "scripted"\n[xarm]\nip = "127.0.0.1"\n')
    assert main(["stations", "check", str(path)]) == 1
    captured = capsys.readouterr()
    assert captured.err == f"{path}: xarm: cannot connect to the xArm at 127.0.0.1: connect socket failed\n"
    assert captured.out == ""


def test_a_wrong_dof_or_a_tcp_outside_the_fence_fails_the_check(tmp_path: Path) -> None:
    path = _write(tmp_path, 'adapter = "xarm_fake"\npolicy = "scripted"\n[xarm]\nip = "10.0.0.7"\ndof = 6\n')
    setup = load_station_file(path)
    assert setup.xarm is not None
    factory = FakeArmFactory(is_radian=True, dof=7, pose_mm_rad=(400.0, 0.0, 900.0, 3.14, 0.0, 0.0))
    setup = dataclasses.replace(setup, xarm=dataclasses.replace(setup.xarm, api_factory=factory))
    out, err = io.StringIO(), io.StringIO()
    assert check_station(setup, path, out, err) == 1
    lines = err.getvalue().splitlines()
    assert lines[0] == f"{path}: xarm: the arm has 7 joints but xarm.dof is 6; set xarm.dof = 7"
    assert "outside the fence" in lines[1] and len(lines) == 2
    assert "OUTSIDE the box" in out.getvalue()


def test_a_bad_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, 'adapter = "xarm"\npolicy = "scripted"\n[xarm]\nip = "10.0.0.7"\ndof = 5\n')
    assert main(["stations", "check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"{path}: xarm.dof: 5 (xArm5) is not supported") and "\n" not in err
    assert main(["stations", "fly"]) == 2
    assert main(["stations", "--help"]) == 0


def test_other_adapters_print_one_observation(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["stations", "check", str(ROOT / "examples/stations/fake.toml")]) == 0
    out = capsys.readouterr().out
    assert "robot0_eef_pos: [" in out and "moved nothing" in out


def test_the_cameras_are_opened_and_described() -> None:
    out, err = io.StringIO(), io.StringIO()
    assert check_station(load_station_file(XARM_FAKE), XARM_FAKE, out, err) == 0, err.getvalue()
    for name in ("external", "wrist"):
        assert f"camera {name}: 128x128, " in out.getvalue()
    assert "stale above 100 ms" in out.getvalue()


def test_a_camera_whose_frames_would_be_stale_fails_the_check(tmp_path: Path) -> None:
    text = XARM_FAKE.read_text(encoding="utf-8")
    slow = text.replace('name = "wrist"              # observation key wrist_image', 'name = "wrist"')
    head, tail = slow.split('name = "wrist"', 1)
    path = _write(tmp_path, head + 'name = "wrist"' + tail.replace("fps = 30.0", "fps = 0.5", 1))
    out, err = io.StringIO(), io.StringIO()
    assert check_station(load_station_file(path), path, out, err) == 1
    problems = err.getvalue().splitlines()
    assert len(problems) == 1 and problems[0].startswith(f"{path}: cameras.wrist: frames would be stale")
