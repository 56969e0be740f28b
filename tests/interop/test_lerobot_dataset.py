"""Episodes -> LeRobot dataset -> episodes, through LeRobot's own writer and reader (lerobot 0.4.4).

Skipped when the ``lerobot`` extra is not installed (docs/interop.md, LeRobot).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.core.episode_format import EpisodeFooter, EpisodeHeader, EpisodeSource, TickRecord
from server.core.episode_metadata import METHOD, PARTICIPANT, ROUND, provenance
from server.core.episode_reader import read_episode
from server.core.episode_writer import EpisodeWriter
from server.interop import lerobot_features as lf
from tests.policy_worker.synthetic import write_demos, write_episode

pytest.importorskip("lerobot")
pytest.importorskip("cv2")

from policy_worker.lerobot_runtime import import_lerobot
from server.interop.lerobot_export import (
    LeRobotExportConfig,
    LeRobotExportError,
    export_lerobot,
)
from server.interop.lerobot_import import LeRobotImportConfig, LeRobotImportError, import_lerobot_dataset

GROUPS = ("xy", "z", "rpy")


def _camera_episode(directory: Path, name: str, seed: int, n: int = 12) -> Path:
    """A collection episode with one 24x32 camera (JPEG frames, format 2), an intervention and
    provenance, as the station records them."""
    rng = np.random.default_rng(seed)
    header = EpisodeHeader(
        episode_id=name,
        source=EpisodeSource.COLLECTION,
        task="lift",
        mode="blendagger",
        action_dim=7,
        group_names=GROUPS,
        observation_shapes={"robot0_eef_pos": (3,), "agentview_image": (24, 32, 3)},
        control_rate_hz=30.0,
        metadata=provenance(round_index=2, method="blendagger", participant="p07"),
        camera_keys=("agentview_image",),
    )
    path = directory / f"{name}.episode"
    writer = EpisodeWriter(path, header)
    for t in range(n):
        image = np.zeros((24, 32, 3), np.uint8)
        image[:, : 2 + t] = (40 + 10 * t, 200 - 5 * t, 90)  # smooth blocks: JPEG keeps them close
        writer.append(
            TickRecord(
                tick=t,
                t_monotonic_s=100.0 + t / 30.0,
                t_wall_s=t / 30.0,
                observation={"robot0_eef_pos": rng.normal(size=3), "agentview_image": image},
                human_action=rng.uniform(-1, 1, 7),
                human_present=t > 4,
                policy_action=rng.uniform(-1, 1, 7),
                policy_available=True,
                blended_action=rng.uniform(-1, 1, 7),
                executed_action=rng.uniform(-1, 1, 7),
                training_target=rng.uniform(-1, 1, 7),
                similarity=rng.uniform(-1, 1, 3),
                magnitude=rng.uniform(0, 1, 3),
                alpha_target=rng.uniform(0, 1, 3),
                alpha=rng.uniform(0, 1, 3),
                intervening=np.array([t > 4, False, t % 3 == 0]),
                confidence=float(rng.uniform()),
                holding=t == 0,
                image_frame_index={"agentview_image": t},
                image_age_s={"agentview_image": 0.01},
            )
        )
    writer.close(EpisodeFooter(n_ticks=n, ended_unix_s=1.0, reason="success", success=True))
    return path


def _load(root: Path) -> Any:
    import_lerobot()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("blendagger/test", root=root)


def _frames(dataset: Any, episode_index: int) -> list[dict[str, Any]]:
    row = dataset.meta.episodes[episode_index]
    return [dataset[i] for i in range(row["dataset_from_index"], row["dataset_to_index"])]


def _stack(frames: list[dict[str, Any]], name: str) -> np.ndarray:
    return np.stack([np.atleast_1d(f[name].numpy()) for f in frames])


def test_low_dim_demos_round_trip_exactly(tmp_path: Path) -> None:
    demos = write_demos(tmp_path / "demos", 3)
    summary = export_lerobot(LeRobotExportConfig((demos,), tmp_path / "ds"))
    assert (summary.n_episodes, summary.n_frames, summary.fps) == (3, 150, 30)
    dataset = _load(tmp_path / "ds")
    assert dataset.num_episodes == 3 and len(dataset) == 150 and dataset.fps == 30
    paths = sorted(demos.glob("*.episode"))
    for number, path in enumerate(paths):
        episode = read_episode(path)
        frames = _frames(dataset, number)
        cols = episode.columns
        np.testing.assert_array_equal(_stack(frames, lf.ACTION), cols["training_target"].astype(np.float32))
        state = np.concatenate(
            [episode.observation["object-state"], episode.observation["robot0_eef_pos"]], 1
        )
        np.testing.assert_array_equal(_stack(frames, lf.STATE), state.astype(np.float32))
        for name in (*lf.ACTION_FIELDS, "alpha", "similarity", "magnitude", "alpha_target"):
            np.testing.assert_array_equal(_stack(frames, lf.feature(name)), cols[name].astype(np.float32))
        np.testing.assert_array_equal(_stack(frames, lf.feature("intervening")), cols["intervening"])
        assert {f["task"] for f in frames} == {"reach"}
        row = dataset.meta.episodes[number]
        assert row[lf.EPISODE_ID] == episode.header.episode_id and row[lf.EPISODE_SOURCE] == "demo"
    names = dataset.meta.features[lf.STATE]["names"]
    assert names[:3] == ["object-state[0]", "object-state[1]", "object-state[2]"]


def test_camera_collection_episode_round_trip_and_provenance(tmp_path: Path) -> None:
    episodes = tmp_path / "episodes"
    episodes.mkdir()
    path = _camera_episode(episodes, "collect-000", 1)
    export_lerobot(LeRobotExportConfig((episodes,), tmp_path / "ds"))
    dataset = _load(tmp_path / "ds")
    assert dataset.meta.features["observation.images.agentview"]["dtype"] == "image"
    episode = read_episode(path)
    frames = _frames(dataset, 0)
    images = np.stack([f["observation.images.agentview"].numpy() for f in frames])  # (T, 3, H, W)
    assert images.shape == (12, 3, 24, 32)
    # PNG is lossless: the decoded JPEG frames of the episode come back exactly.
    np.testing.assert_array_equal(
        np.rint(images.transpose(0, 2, 3, 1) * 255), episode.observation["agentview_image"]
    )
    np.testing.assert_array_equal(_stack(frames, lf.feature("holding"))[:, 0], episode.columns["holding"])
    np.testing.assert_array_equal(
        _stack(frames, lf.feature("human_present"))[:, 0], episode.columns["human_present"]
    )
    np.testing.assert_array_equal(
        _stack(frames, lf.feature("confidence"))[:, 0], episode.columns["confidence"].astype(np.float32)
    )
    row = dataset.meta.episodes[0]
    assert (row[lf.EPISODE_ROUND], row[lf.EPISODE_METHOD], row[lf.EPISODE_PARTICIPANT]) == (
        2,
        "blendagger",
        "p07",
    )
    assert row[lf.EPISODE_SOURCE] == "collection" and row["tasks"] == ["lift"]
    assert json.loads(row[lf.EPISODE_METADATA_JSON])["footer"]["success"] is True

    imported = import_lerobot_dataset(LeRobotImportConfig(tmp_path / "ds", tmp_path / "back"))
    back = read_episode(imported.paths[0])
    assert back.header.source is EpisodeSource.DEMO and back.header.task == "lift"
    assert back.header.camera_keys == ("agentview_image",)
    meta = back.header.metadata
    assert (meta[ROUND], meta[METHOD], meta[PARTICIPANT]) == (2, "blendagger", "p07")
    assert meta["lerobot_original_source"] == "collection"
    np.testing.assert_array_equal(
        back.columns["training_target"], episode.columns["training_target"].astype(np.float32)
    )
    np.testing.assert_array_equal(back.columns["intervening"], episode.columns["intervening"])
    np.testing.assert_allclose(
        back.observation["robot0_eef_pos"], episode.observation["robot0_eef_pos"], atol=1e-6
    )
    # JPEG again on the way back into the episode format: within JPEG's tolerance.
    error = np.abs(
        back.observation["agentview_image"].astype(int) - episode.observation["agentview_image"].astype(int)
    )
    assert error.mean() < 3.0


def test_import_as_demos_then_train_a_step(tmp_path: Path) -> None:
    from policy_worker.dataset import EpisodeDataset, load_episodes
    from policy_worker.training import base_config, train_policy

    demos = write_demos(tmp_path / "demos", 2)
    write_episode(demos, "collect-0", EpisodeSource.COLLECTION, 7, intervene=(5, 20))
    export_lerobot(LeRobotExportConfig((demos,), tmp_path / "ds", sources=("demo", "collection")))
    summary = import_lerobot_dataset(LeRobotImportConfig(tmp_path / "ds", tmp_path / "imported"))
    assert len(summary.paths) == 3 and summary.n_frames == 150
    episodes = load_episodes([tmp_path / "imported"])
    assert {e.header.source for e in episodes} == {EpisodeSource.DEMO}
    assert set(episodes[0].observation) == {"object-state", "robot0_eef_pos"}
    config = base_config(
        "cpu-small", (tmp_path / "imported",), tmp_path / "ckpt", num_steps=1, progress=False, torch_threads=1
    )
    assert len(EpisodeDataset(episodes, config.model)) == 150
    checkpoint = train_policy(config)
    assert (Path(checkpoint) / "config.json").exists() or any(Path(checkpoint).iterdir())


def test_bad_input_gets_one_line_errors(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(LeRobotExportError, match=r"no \.episode files"):
        export_lerobot(LeRobotExportConfig((empty,), tmp_path / "a"))
    demos = write_demos(tmp_path / "demos", 1)
    (tmp_path / "exists").mkdir()
    with pytest.raises(LeRobotExportError, match="already exists"):
        export_lerobot(LeRobotExportConfig((demos,), tmp_path / "exists"))
    torn = tmp_path / "torn"
    torn.mkdir()
    data = (demos / "demo-000.episode").read_bytes()
    (torn / "t.episode").write_bytes(data[: len(data) - 7])
    with pytest.raises(LeRobotExportError, match="was cut"):
        export_lerobot(LeRobotExportConfig((torn,), tmp_path / "b"))
    mixed = tmp_path / "mixed"
    write_demos(mixed, 1)
    write_episode(mixed, "img", EpisodeSource.DEMO, 3, image_hw=8)
    with pytest.raises(LeRobotExportError, match="differs from the first episode"):
        export_lerobot(LeRobotExportConfig((mixed,), tmp_path / "c"))
    with pytest.raises(LeRobotExportError, match="valid: demo, collection, evaluation"):
        LeRobotExportConfig((demos,), tmp_path / "d", sources=("demos",))
    with pytest.raises(LeRobotImportError, match="not a LeRobot dataset root"):
        import_lerobot_dataset(LeRobotImportConfig(empty, tmp_path / "e"))
    assert not any((tmp_path / name).exists() for name in ("a", "b", "c"))


def test_video_features_are_written_by_lerobots_encoder(tmp_path: Path) -> None:
    """``--image-encoding video``: LeRobot's own encoder writes the MP4 and its metadata. LeRobot's
    reader needs torchcodec + FFmpeg to decode it (absent here), so the frames are checked with
    PyAV, within the codec's tolerance."""
    av = pytest.importorskip("av")
    episodes = tmp_path / "episodes"
    episodes.mkdir()
    episode = read_episode(_camera_episode(episodes, "collect-000", 2))
    export_lerobot(LeRobotExportConfig((episodes,), tmp_path / "ds", image_encoding="video", vcodec="h264"))
    dataset = _load(tmp_path / "ds")
    info = dataset.meta.features["observation.images.agentview"]
    assert info["dtype"] == "video" and info["info"]["video.codec"] == "h264"
    actions = np.stack(dataset.hf_dataset.with_format("numpy")[lf.ACTION])  # the parquet side, no video
    np.testing.assert_array_equal(actions, episode.columns["training_target"].astype(np.float32))
    (video,) = (tmp_path / "ds" / "videos").rglob("*.mp4")
    with av.open(str(video)) as container:
        frames = np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])
    assert frames.shape == (12, 24, 32, 3)
    assert np.abs(frames.astype(int) - episode.observation["agentview_image"].astype(int)).mean() < 12.0
    with pytest.raises(LeRobotImportError, match="torchcodec and FFmpeg"):
        import_lerobot_dataset(LeRobotImportConfig(tmp_path / "ds", tmp_path / "back"))


def test_the_cli_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from server.cli.main import main

    demos = write_demos(tmp_path / "demos", 2)
    assert main(["export-lerobot", "--episode-dirs", str(demos), "--output-root", str(tmp_path / "ds")]) == 0
    assert "2 episodes, 100 frames at 30 fps" in capsys.readouterr().out
    assert main(["export-lerobot", "--episode-dirs", str(demos), "--output-root", str(tmp_path / "ds")]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (
        main(["import-lerobot", "--dataset-root", str(tmp_path / "ds"), "--output-dir", str(tmp_path / "in")])
        == 0
    )
    assert "2 demo episodes, 100 ticks" in capsys.readouterr().out
    assert (
        main(["import-lerobot", "--dataset-root", str(tmp_path / "ds"), "--output-dir", str(tmp_path / "in")])
        == 2
    )
    assert "import into an empty folder" in capsys.readouterr().err
