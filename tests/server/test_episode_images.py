"""Camera frames in the episode file (format version 2): JPEG per camera per tick in the tick blocks,
read back decoded; version 1 files still read; bad frames refused; ``kill -9`` loses under ~1 s."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from robot_adapters.cameras import FakeCameraConfig, FakeFrameSource, read_stamp
from server.core.episode_format import (
    FORMAT_VERSION,
    EpisodeFooter,
    EpisodeFormatError,
    EpisodeHeader,
    EpisodeSource,
    TickRecord,
)
from server.core.episode_images import decode_jpeg, encode_jpeg
from server.core.episode_reader import read_episode
from server.core.episode_records import encode_record
from server.core.episode_writer import EpisodeWriter, append_footer

ROOT = Path(__file__).resolve().parents[2]
KEYS = ("external_image", "wrist_image")
SHAPE = (48, 64, 3)
HEADER = EpisodeHeader(
    episode_id="cams",
    source=EpisodeSource.DEMO,
    task="lift",
    mode="teleop",
    action_dim=7,
    group_names=("xy", "z", "rot"),
    observation_shapes={"robot0_eef_pos": (3,), "external_image": SHAPE, "wrist_image": SHAPE},
    control_rate_hz=30.0,
    camera_keys=KEYS,
)


def _frames(n: int) -> list[np.ndarray]:
    source = FakeFrameSource(FakeCameraConfig(width_px=SHAPE[1], height_px=SHAPE[0]))
    source.open()
    return [source.image(i, 100.0 + i / 30) for i in range(n)]


def _tick(i: int, frames: list[np.ndarray]) -> TickRecord:
    a = np.zeros(7)
    return TickRecord(
        tick=i,
        t_monotonic_s=i / 30,
        t_wall_s=1000 + i / 30,
        observation={
            "robot0_eef_pos": np.full(3, float(i)),
            "external_image": frames[i],
            "wrist_image": frames[-1 - i],
        },
        human_action=a,
        human_present=False,
        policy_action=a,
        policy_available=True,
        blended_action=a,
        executed_action=a,
        training_target=a,
        similarity=np.ones(3),
        magnitude=np.zeros(3),
        alpha_target=np.ones(3),
        alpha=np.ones(3),
        intervening=np.zeros(3, bool),
        confidence=1.0,
        image_frame_index={"external_image": i, "wrist_image": 100 - i},
        image_age_s={"external_image": 0.01 * i, "wrist_image": 0.02},
    )


def _psnr_db(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 10 * np.log10(255.0**2 / max(mse, 1e-12))


def test_frames_round_trip_as_jpeg_through_the_blocks(tmp_path: Path) -> None:
    frames = _frames(10)
    writer = EpisodeWriter(tmp_path / "cams.episode", HEADER)
    for i in range(10):
        writer.append(_tick(i, frames))
        if i == 4:
            writer.flush()  # two blocks
    writer.close(EpisodeFooter(10, 2000.0))
    episode = read_episode(tmp_path / "cams.episode")
    assert episode.header.format_version == FORMAT_VERSION == 2
    assert episode.header.camera_keys == KEYS and episode.header.image_quality == 90
    ext, wrist = episode.observation["external_image"], episode.observation["wrist_image"]
    assert ext.dtype == np.uint8 and ext.shape == (10, *SHAPE)
    for i in range(10):
        assert _psnr_db(ext[i], frames[i]) > 30
        assert read_stamp(ext[i]).number == i and read_stamp(wrist[i]).number == 9 - i
    np.testing.assert_array_equal(episode.image_frame_index["external_image"], np.arange(10))
    np.testing.assert_allclose(episode.image_age_s["external_image"], 0.01 * np.arange(10))
    np.testing.assert_array_equal(episode.observation["robot0_eef_pos"][:, 0], np.arange(10))
    # A frame costs a few KB, not its raw 9 KB: the file is far smaller than raw frames would be.
    assert (tmp_path / "cams.episode").stat().st_size < 0.5 * 10 * 2 * np.prod(SHAPE)
    light = read_episode(tmp_path / "cams.episode", images=False)
    assert set(light.observation) == {"robot0_eef_pos"}
    np.testing.assert_array_equal(light.image_frame_index["wrist_image"], 100 - np.arange(10))


def test_version_1_files_still_read() -> None:
    """The fixture is an episode written by the version-1 writer (before camera frames)."""
    fixture = json.loads((Path(__file__).parent / "fixtures" / "episode_format_v1.json").read_text())
    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"v1-{os.getpid()}.episode"
    path.write_bytes(bytes.fromhex(fixture["hex"]))
    try:
        episode = read_episode(path)
    finally:
        path.unlink()
    assert episode.header.format_version == 1 and episode.header.camera_keys == ()
    assert episode.n_ticks == fixture["expected"]["n_ticks"]
    np.testing.assert_allclose(episode.columns["alpha"], fixture["expected"]["alpha"])
    assert episode.footer is not None and episode.footer.reason == fixture["expected"]["reason"]


def test_headers_and_ticks_with_bad_frames_are_refused(tmp_path: Path) -> None:
    frames = _frames(2)
    bad_headers = {
        "must be an (H, W, 3) observation of the header, got (3,)": replace(
            HEADER, camera_keys=("robot0_eef_pos",)
        ),
        "'missing_image' must be an (H, W, 3) observation of the header, got none": replace(
            HEADER, camera_keys=("missing_image",)
        ),
        "repeat a key": replace(HEADER, camera_keys=("wrist_image", "wrist_image")),
        "image_quality": replace(HEADER, image_quality=0),
        "need format_version 2": replace(HEADER, format_version=1),
        "format_version 3": replace(HEADER, format_version=3),
    }
    for message, header in bad_headers.items():
        with pytest.raises(EpisodeFormatError, match=re.escape(message)):
            EpisodeWriter(tmp_path / f"bad-{abs(hash(message))}.episode", header)
    assert not list(tmp_path.glob("bad-*"))  # nothing was created
    writer = EpisodeWriter(tmp_path / "cams.episode", HEADER)
    good = _tick(0, frames)
    float_frame = {**good.observation, "wrist_image": frames[0].astype(np.float32)}
    with pytest.raises(EpisodeFormatError, match="must be uint8 of shape"):
        writer.append(replace(good, observation=float_frame))
    with pytest.raises(EpisodeFormatError, match="needs an integer frame index"):
        writer.append(replace(good, image_frame_index={"external_image": 0}))
    with pytest.raises(EpisodeFormatError, match="finite age"):
        writer.append(replace(good, image_age_s={"external_image": 0.0, "wrist_image": float("nan")}))
    writer.append(good)
    writer.close(EpisodeFooter(1, 1.0))
    assert read_episode(tmp_path / "cams.episode").n_ticks == 1


def test_a_damaged_frame_is_a_format_error_not_a_crash(tmp_path: Path) -> None:
    path = tmp_path / "cams.episode"
    writer = EpisodeWriter(path, HEADER)
    writer.append(_tick(0, _frames(2)))
    writer.close(EpisodeFooter(1, 1.0))
    episode = read_episode(path)
    # A block whose CRC is right but whose JPEG bytes are not a JPEG (a writer bug, a foreign file).
    block = {"kind": "ticks", **{k: v[:1] for k, v in episode.columns.items()}}
    block["observation"] = {"robot0_eef_pos": episode.observation["robot0_eef_pos"][:1]}
    block["images"] = {"external_image": [b"not a jpeg"], "wrist_image": [encode_jpeg(_frames(1)[0])]}
    block["image_frame_index"] = {k: np.zeros(1, np.int64) for k in KEYS}
    block["image_age_s"] = {k: np.zeros(1) for k in KEYS}
    damaged = tmp_path / "damaged.episode"
    damaged.write_bytes(path.read_bytes() + encode_record(block))
    with pytest.raises(EpisodeFormatError, match="not a JPEG"):
        read_episode(damaged)
    block["images"] = {"external_image": [encode_jpeg(_frames(1)[0])]}  # and none of the wrist
    damaged.write_bytes(path.read_bytes() + encode_record(block))
    with pytest.raises(EpisodeFormatError, match="no frames for this camera"):
        read_episode(damaged)
    with pytest.raises(EpisodeFormatError, match="not a JPEG of shape"):
        decode_jpeg(encode_jpeg(_frames(1)[0]), (10, 10, 3), "here")


def test_kill_9_loses_at_most_about_a_second_images_included(tmp_path: Path) -> None:
    """A station recording two fake cameras in a subprocess is SIGKILLed; the file is then read."""
    out = tmp_path / "episodes"
    child = subprocess.Popen(
        [sys.executable, "-m", "tests.station.camera_recording_child", str(out)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert child.stdout is not None
        line = child.stdout.readline()
        assert line.startswith("recording "), line
        path = Path(line.split(" ", 1)[1].strip())
        # Three blocks on disk, a fourth pending: waited for by what the file holds, not by the
        # clock, since a loaded machine runs the child's loop below 30 Hz.
        _wait_for_ticks_on_disk(path, 60, deadline_s=60.0)
        time.sleep(0.5)
        killed_at_s = time.monotonic()  # the same clock the loop stamps ticks with
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    episode = read_episode(path)
    assert episode.interrupted and episode.n_ticks >= 60
    lost_s = killed_at_s - float(episode.columns["t_monotonic_s"][-1])
    assert lost_s <= 1.35, f"lost {lost_s:.2f} s of ticks"  # flush every 1 s, the thread wakes every 0.25 s
    for key in ("external_image", "wrist_image"):
        numbers = np.array([read_stamp(image).number for image in episode.observation[key]])
        assert len(numbers) == episode.n_ticks and np.all(np.diff(numbers) >= 0)
    closed = append_footer(path, EpisodeFooter(0, time.time(), reason="interrupted"))  # recovery
    assert closed.n_ticks == episode.n_ticks and closed.observation["wrist_image"].shape[1:] == (128, 128, 3)


def _wait_for_ticks_on_disk(path: Path, n_ticks: int, deadline_s: float) -> None:
    give_up = time.monotonic() + deadline_s
    while time.monotonic() < give_up:
        try:
            if read_episode(path).n_ticks >= n_ticks:
                return
        except (OSError, EpisodeFormatError):  # not created yet, or a block half written
            pass
        time.sleep(0.1)
    raise AssertionError(f"{path} did not hold {n_ticks} ticks within {deadline_s:.0f} s")


def _camera_episode(directory: Path, episode_id: str = "cams", n: int = 6) -> Path:
    header = replace(
        HEADER,
        episode_id=episode_id,
        observation_shapes={**HEADER.observation_shapes, "robot0_joint_pos": (7,)},
    )
    frames = _frames(n)
    writer = EpisodeWriter(directory / f"{episode_id}.episode", header)
    for i in range(n):
        tick = _tick(i, frames)
        writer.append(
            replace(tick, observation={**tick.observation, "robot0_joint_pos": np.full(7, 0.1 * i)})
        )
    writer.close(EpisodeFooter(n, 2000.0, reason="success", success=True))
    return directory / f"{episode_id}.episode"


def test_the_hdf5_export_writes_decoded_frames_as_robomimic_does(tmp_path: Path) -> None:
    h5py = pytest.importorskip("h5py")
    from server.lab.export_hdf5 import EpisodeLabels, export_episodes

    episode = read_episode(_camera_episode(tmp_path))
    export_episodes([(episode, EpisodeLabels(success=True))], tmp_path / "out.hdf5", {})
    with h5py.File(tmp_path / "out.hdf5") as file:
        demo = file["data/demo_0"]
        images = demo["obs/wrist_image"]
        assert images.dtype == np.uint8 and images.shape == (6, *SHAPE)
        assert [read_stamp(image).number for image in images[:]] == [5, 4, 3, 2, 1, 0]
        assert demo["next_obs/external_image"].shape == (6, *SHAPE)
        np.testing.assert_array_equal(demo["camera_frame_index/external_image"][:], np.arange(6))
        np.testing.assert_allclose(demo["camera_frame_age_s/wrist_image"][:], 0.02)
        assert json.loads(demo.attrs["camera_keys"]) == list(KEYS)


def test_the_dataset_decodes_frames_and_the_analysis_skips_them(tmp_path: Path) -> None:
    from policy_worker.config import preset
    from policy_worker.dataset import EpisodeDataset
    from server.analysis.pipeline import load_episodes

    _camera_episode(tmp_path, "a")
    _camera_episode(tmp_path, "b")
    model = replace(preset("cpu-visual").model, crop_hw=(32, 32))  # the test's frames are 64x48
    dataset = EpisodeDataset.from_dirs((tmp_path,), model)
    assert dataset.layout.image_keys == KEYS
    batch = dataset.batch(np.arange(4))
    assert batch["image/wrist_image"].dtype == np.uint8 and batch["image/wrist_image"].shape == (4, 2, *SHAPE)
    loaded = load_episodes([tmp_path], "robot0_joint_pos")
    assert [set(e.observation) for e in loaded.episodes] == [{"robot0_joint_pos"}] * 2
