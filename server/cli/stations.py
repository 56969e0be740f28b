"""``blendagger stations check FILE``: a station file against its hardware, moving nothing.

For an xArm station (``adapter = "xarm"`` or ``"xarm_fake"``) it connects to the arm with the
read-only probe (:func:`robot_adapters.xarm_state.probe_arm`: connect, getters, disconnect; no
enable, no mode or state change, no motion, no fence set), prints one observation (joints, TCP
pose, gripper), the fence and speed caps the adapter *would* set beside what the controller has
now, and what would stop the station (the arm's DoF differs from the file's, the TCP is outside
the fence). For the fake and MuJoCo adapters it connects the adapter and prints one observation.
Exit codes: 0 ready, 1 unreachable or a problem (one line on stderr per problem), 2 a bad file.
Then each camera of the file (``[[cameras]]``) is opened, its first frames are read for about one
second, and its resolution, measured rate and frame age are printed beside the stale limit; a
camera that does not deliver, or whose frames would be stale, is a problem (exit 1). MuJoCo
cameras render the connected simulation.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, TextIO

import numpy as np
import tyro

from robot_adapters.base import AdapterError, RobotAdapter
from robot_adapters.cameras import CameraError
from robot_adapters.xarm_state import FINGER_OPEN_M, STATE_NAMES, XArmProbe, inside, probe_arm
from server.cli.dataclass_cli import parse
from server.cli.station_build import build_adapter, build_cameras, xarm_config
from server.cli.station_file import StationFileError, load_station_file
from server.cli.station_setup import StationSetup
from server.station.camera_hub import CameraHubError

USAGE = "usage: blendagger stations check FILE   (connect to the station's robot, read, move nothing)"


@dataclass(frozen=True)
class StationsCheckCommand:
    """Check a station file against its robot: connect, print one observation and the fence the
    adapter would set, and move nothing (exit 1 if the robot is unreachable or would not start)."""

    station_file: Annotated[Path, tyro.conf.Positional]
    """the station file (TOML, see examples/stations/)"""


def stations_main(argv: Sequence[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0
    if argv[0] != "check":
        print(f"blendagger stations: unknown command {argv[0]!r}; valid: check", file=sys.stderr)
        return 2
    command = parse(StationsCheckCommand, argv[1:], "blendagger stations check")
    try:
        setup = load_station_file(command.station_file)
    except StationFileError as exc:
        print(exc, file=sys.stderr)
        return 2
    return check_station(setup, command.station_file, sys.stdout, sys.stderr)


def check_station(setup: StationSetup, path: Path, out: TextIO, err: TextIO) -> int:
    """Print what the station's robot reports; 0 ready, 1 unreachable or a problem."""
    if setup.adapter in ("xarm", "xarm_fake"):
        config = xarm_config(setup)
        try:
            probe = probe_arm(config)
        except AdapterError as exc:
            print(f"{path}: xarm: {exc}", file=err)
            return 1
        where = "the in-process SDK fake, no hardware" if setup.adapter == "xarm_fake" else "a real arm"
        print(f"{path}: adapter {setup.adapter} ({where}) at {config.ip}", file=out)
        print("\n".join(describe_probe(probe, setup)), file=out)
        for problem in probe.problems:
            print(f"{path}: xarm: {problem}", file=err)
        camera_problems = check_cameras(setup, None, path, out, err)
        return 1 if probe.problems or camera_problems else 0
    adapter = build_adapter(setup)
    try:
        with adapter:
            observation = adapter.observe()
            print(f"{path}: adapter {setup.adapter} ({adapter.spec.name}); one observation:", file=out)
            for key, value in observation.items():
                print(f"  {key}: {_numbers(value)}", file=out)
            print("moved nothing: connect and observe only", file=out)
            camera_problems = check_cameras(setup, adapter, path, out, err)
    except AdapterError as exc:
        print(f"{path}: {setup.adapter}: {exc}", file=err)
        return 1
    return 1 if camera_problems else 0


def check_cameras(
    setup: StationSetup,
    adapter: RobotAdapter | None,
    path: Path,
    out: TextIO,
    err: TextIO,
    watch_s: float = 1.0,
) -> int:
    """Open the station's cameras, watch them for ``watch_s``, print what each delivers; the
    number of problems (each one line on ``err``)."""
    if not setup.cameras:
        print("cameras:  none in this station file", file=out)
        return 0
    try:
        hub = build_cameras(setup, adapter)
        assert hub is not None
        hub.start()
    except (CameraError, CameraHubError, ValueError) as exc:
        print(f"{path}: cameras: {exc}", file=err)
        return 1
    problems = 0
    try:
        first = {name: hub.latest(name) for name in hub.names}
        time.sleep(watch_s)
        for name in hub.names:
            frame, status = hub.latest(name), hub.status(name)
            start = first[name]
            if frame is None or start is None:
                print(f"{path}: cameras.{name}: no frame ({status.state.value}: {status.reason})", file=err)
                problems += 1
                continue
            fps = (frame.index - start.index) / watch_s
            age_s = frame.age_s()
            print(
                f"camera {name}: {frame.image.shape[1]}x{frame.image.shape[0]}, {fps:.1f} frames/s, "
                f"newest frame {age_s * 1000:.0f} ms old (stale above {hub.stale_limit_s * 1000:.0f} ms)",
                file=out,
            )
            if age_s > hub.stale_limit_s or fps <= 0:
                print(
                    f"{path}: cameras.{name}: frames would be stale ({age_s * 1000:.0f} ms old, "
                    f"{fps:.1f}/s); raise camera_stale_limit_s or fix the camera",
                    file=err,
                )
                problems += 1
    finally:
        hub.close()
    return problems


def describe_probe(probe: XArmProbe, setup: StationSetup) -> list[str]:
    """The probe as lines: the arm, one observation, the box, the fence to set and the one set now."""
    config = setup.xarm
    assert config is not None
    obs = probe.observation
    tcp = obs["robot0_eef_pos"]
    pose = f"x {tcp[0]:.4f} y {tcp[1]:.4f} z {tcp[2]:.4f} m"
    where = (
        "inside the box" if inside(tcp, config.workspace_min_m, config.workspace_max_m) else "OUTSIDE the box"
    )
    state = STATE_NAMES.get(probe.state, "unknown")
    finger = float(obs["robot0_gripper_qpos"][0])
    gripper = (
        f"opening {finger:.4f} m per finger of {FINGER_OPEN_M} ({config.gripper_open_pos:g} open .. "
        f"{config.gripper_closed_pos:g} closed, {config.gripper_speed_rpm:g} r/min)"
        if config.has_gripper
        else "none (has_gripper = false)"
    )
    box = ", ".join(
        f"{a} {lo:.3f}..{hi:.3f}"
        for a, lo, hi in zip("xyz", config.workspace_min_m, config.workspace_max_m, strict=True)
    )
    now = probe.safety_now
    fence_now = (
        "on" if now.fence_on else ("off" if now.fence_on is not None else "not reported (firmware < 1.2.11)")
    )
    lines = [
        f"arm:      {probe.axis} joints (xarm.dof = {config.dof}), firmware {probe.version}, state "
        f"{probe.state} ({state}), mode {probe.mode}, error {probe.error_code}, warning {probe.warn_code}",
        f"joints:   {_numbers(obs['robot0_joint_pos'])} rad",
        f"tcp:      {pose}, quaternion xyzw {_numbers(obs['robot0_eef_quat'])} ({where})",
        f"gripper:  {gripper}",
        f"box:      {box} m (commands stop at its faces)",
        f"fence:    would set {_fence(probe.fence_to_set_mm)} mm (box + {config.fence_margin_m * 1000:.0f} "
        f"mm), fence on, reduced mode on, TCP <= {config.reduced_max_tcp_speed_mm_s:g} mm/s",
        f"          set now:  {_fence(now.boundary_mm)} mm, fence {fence_now}, reduced mode "
        f"{'on' if now.reduced_mode_on else 'off'}, TCP <= {now.max_tcp_speed_mm_s:g} mm/s",
        f"speeds:   <= {config.max_linear_mm_s:g} mm/s and <= {config.max_angular_rad_s:g} rad/s (norms); "
        f"the arm stops {config.command_duration_s:g} s after the last command",
    ]
    lines += [f"note:     {note}" for note in probe.notes]
    lines.append("moved nothing: read-only calls only (connect, get_*, disconnect)")
    return lines


def _fence(boundary_mm: Sequence[int]) -> str:
    b = list(boundary_mm)  # x_max, x_min, y_max, y_min, z_max, z_min
    return f"x {b[1]}..{b[0]}, y {b[3]}..{b[2]}, z {b[5]}..{b[4]}"


def _numbers(value: object) -> str:
    return np.array2string(
        np.asarray(value, dtype=np.float64), precision=4, suppress_small=True, max_line_width=200
    )
