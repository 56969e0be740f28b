"""``[[cameras]]`` in station files: what each table builds, and one line naming the key for
every table that cannot work (before anything starts)."""

from __future__ import annotations

from pathlib import Path

import pytest

from robot_adapters.cameras import FakeCameraConfig, MujocoCameraConfig, OpenCVConfig, RealSenseConfig
from server.cli.serve_args import ServeCommand, parse_station_command
from server.cli.station_build import build_adapter, build_cameras
from server.cli.station_file import StationFileError, load_station_file

ROOT = Path(__file__).resolve().parents[2]
TOP = 'adapter = "xarm_fake"\npolicy = "scripted"\n'
XARM = TOP + '[xarm]\nip = "10.0.0.2"\ndof = 6\n'


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "station.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_xarm_fake_has_the_papers_two_cameras_at_128_px() -> None:
    setup = load_station_file(ROOT / "examples" / "stations" / "xarm_fake.toml")
    assert [(c.name, c.backend, c.width_px, c.height_px) for c in setup.cameras] == [
        ("external", "fake", 128, 128),
        ("wrist", "fake", 128, 128),
    ]
    assert setup.station.camera_stale_s == pytest.approx(3 / 30)  # three control periods
    hub = build_cameras(setup, build_adapter(setup))
    assert hub is not None and hub.names == ("external", "wrist")
    assert hub.observation_shapes == {"external_image": (128, 128, 3), "wrist_image": (128, 128, 3)}
    assert hub.stale_limit_s == pytest.approx(0.1)


def test_each_backend_gets_its_settings(tmp_path: Path) -> None:
    text = (
        TOP
        + "camera_stale_limit_s = 0.25\n"
        + XARM.removeprefix(TOP)
        + (
            '[[cameras]]\nname = "webcam"\nbackend = "opencv"\ndevice = "2"\nfourcc = "MJPG"\nwidth_px = 96\n'
            '[[cameras]]\nname = "file"\nbackend = "opencv"\ndevice = "/data/run.mp4"\n'
            '[[cameras]]\nname = "rs"\nbackend = "realsense"\nserial = "123"\ncapture_width_px = 848\n'
            "capture_height_px = 480\nfps = 15.0\n"
            '[[cameras]]\nname = "fake"\nlag_s = 0.02\n'
        )
    )
    setup = load_station_file(_write(tmp_path, text))
    assert setup.station.camera_stale_s == 0.25
    webcam, file, realsense, fake = (c.frame_source_config() for c in setup.cameras)
    assert webcam == OpenCVConfig("webcam", 2, 640, 480, 30.0, fourcc="MJPG")  # an index is an int
    assert isinstance(file, OpenCVConfig) and file.device == "/data/run.mp4"
    assert realsense == RealSenseConfig("rs", "123", 848, 480, 15.0)
    assert fake == FakeCameraConfig("fake", 128, 128, 30.0, lag_s=0.02)  # rendered at the output size
    assert setup.cameras[0].capture_config().output_width_px == 96
    mujoco_text = (
        'adapter = "mujoco"\npolicy = "scripted"\n[[cameras]]\nname = "agentview"\nbackend = "mujoco"\n'
    )
    (agentview,) = load_station_file(_write(tmp_path, mujoco_text)).cameras
    config = agentview.frame_source_config()
    assert isinstance(config, MujocoCameraConfig) and config.camera == "agentview"
    assert config.visible_geom_groups == (1, 2)  # robosuite's visual geoms, not its collision meshes


def test_flags_keep_the_files_cameras(tmp_path: Path) -> None:
    path = _write(tmp_path, XARM + '[[cameras]]\nname = "external"\n')
    command = parse_station_command(ServeCommand, ["--station", str(path), "--port", "9001"], "serve")
    assert [c.name for c in command.setup.cameras] == ["external"] and command.setup.server.port == 9001


@pytest.mark.parametrize(
    ("table", "line"),
    [
        (
            'name = "a"\nbackend = "webcam"',
            "cameras[0].backend: must be one of 'fake', 'opencv', 'realsense', 'mujoco'",
        ),
        ('name = "a"\ndevice = "0"', "cameras[0].device: applies to backend opencv, not 'fake'"),
        ('name = "a"\nbackend = "opencv"', "cameras[0].backend: device is required for backend 'opencv'"),
        ('name = "a"\nserial = "1"', "cameras[0].serial: applies to backend realsense"),
        ('name = "a"\nwidth_px = 0', "cameras[0].width_px: must be a positive number of pixels, got 0"),
        ('name = "a"\ncapture_width_px = 64', "cameras[0].capture_width_px: needs capture_height_px"),
        ('name = "a"\nfps = -1.0', "cameras[0].fps: camera a: fps must be positive, got -1.0"),
        ('name = "a b"', "cameras[0].name: camera name 'a b' must be non-empty letters, digits"),
        ('name = "a"\nlag_s = 99.0', "cameras[0].lag_s: must be in [0, 60) s"),
        ('name = "a"\nbackend = "mujoco"', "cameras[0].backend: mujoco cameras need adapter = 'mujoco'"),
        ('name = "a"\n[[cameras]]\nname = "a"', "cameras[1].name: camera 'a' is named twice"),
        ('name = "a"\nzoom = 2', "cameras[0].zoom: unknown key; valid here: backend, capture_height_px"),
        ('name = "a"\nfourcc = "MJPEG"\nbackend = "opencv"\ndevice = "0"', "fourcc must be 4 characters"),
    ],
)
def test_bad_camera_tables_are_one_line_naming_the_key(tmp_path: Path, table: str, line: str) -> None:
    path = _write(tmp_path, XARM + "[[cameras]]\n" + table + "\n")
    with pytest.raises(StationFileError) as error:
        load_station_file(path)
    message = str(error.value)
    assert "\n" not in message and message.startswith(f"{path}: ")
    assert line in message


def test_the_stale_limit_and_adapter_rendered_keys_are_checked(tmp_path: Path) -> None:
    with pytest.raises(StationFileError, match="camera_stale_limit_s: must be a positive finite number"):
        load_station_file(_write(tmp_path, TOP + "camera_stale_limit_s = -0.1\n" + XARM.removeprefix(TOP)))
    twice = (
        'adapter = "mujoco"\npolicy = "scripted"\n[mujoco]\ncameras = ["agentview"]\n'
        '[[cameras]]\nname = "agentview"\nbackend = "mujoco"\n'
    )
    with pytest.raises(StationFileError, match="agentview_image is also rendered by the adapter"):
        load_station_file(_write(tmp_path, twice))
