"""The simulated study on camera observations: demos, collection and evaluation episodes record
the rendered cameras, and the policies (base and fine-tuned) read them."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import pytest

from server.core.episode_format import EpisodeSource
from server.core.episode_reader import iter_episodes
from server.experiment.config import profile
from server.experiment.runner import ExperimentRunner, Ledger, Paths
from server.experiment.sim_station import SimCameraError, SimCameras

CAMERAS = ("agentview", "robot0_eye_in_hand")
KEYS = {f"{camera}_image" for camera in CAMERAS}


def test_the_station_renders_the_cameras_the_policy_reads() -> None:
    low = {"robot0_eef_pos": (3,), "object-state": (10,)}
    assert SimCameras.for_observations(low) == SimCameras()
    shapes = {**low, "robot0_eye_in_hand_image": (64, 96, 3), "agentview_image": (64, 96, 3)}
    assert SimCameras.for_observations(shapes) == SimCameras(("agentview", "robot0_eye_in_hand"), 64, 96)
    with pytest.raises(SimCameraError, match="one size"):
        SimCameras.for_observations({**shapes, "agentview_image": (84, 84, 3)})
    with pytest.raises(SimCameraError, match="<camera>_image"):
        SimCameras.for_observations({**low, "wrist_rgb": (84, 84, 3)})


@pytest.mark.slow
def test_a_visual_experiment_records_and_reads_cameras(tmp_path: Path) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    config = replace(
        profile("cpu-visual", "lift", ("blendagger",)),
        rounds=1,
        episodes_per_round=1,
        eval_rollouts=1,
        n_demos=2,
        base_train_steps=4,
        finetune_steps=2,
        max_episode_ticks=24,
        eval_workers=1,
        batch_size=8,
        profile="custom",
    )
    ExperimentRunner(config, tmp_path, command="pytest visual").run()
    ledger = Ledger.open(tmp_path / "ledger.json")
    sources = set()
    for episode in iter_episodes(tmp_path):  # recursive: demos, methods/*/episodes, evaluations
        sources.add(episode.header.source)
        for key in KEYS:
            assert episode.header.observation_shapes[key] == (84, 84, 3), episode.header.episode_id
            assert episode.observation[key].shape == (episode.n_ticks, 84, 84, 3)
            assert episode.observation[key].std() > 5.0  # rendered, not blank
    assert sources == {EpisodeSource.DEMO, EpisodeSource.COLLECTION, EpisodeSource.EVALUATION}
    from policy_worker.checkpoint import read_checkpoint_config

    tuned = Path(ledger.steps["blendagger/round_1/seed_0/fine_tune"]["result"]["checkpoint"])
    for checkpoint in (Paths(tmp_path).base_checkpoint, tuned):
        data = read_checkpoint_config(checkpoint)
        assert set(data["layout"]["image_keys"]) == KEYS
        assert data["info"]["preset"] == "cpu-visual"
