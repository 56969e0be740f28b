"""Dataset reader and IWR sampler over the server's episode format."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from policy_worker.config import ModelConfig
from policy_worker.dataset import AnchorKind, BatchSampler, EpisodeDataset, load_episodes, resolve_layout
from policy_worker.errors import ConfigError
from server.core.episode_format import EpisodeSource
from tests.policy_worker.synthetic import write_episode


@pytest.fixture
def mixed_dir(tmp_path: Path) -> Path:
    """2 demos (40 ticks) and 2 collection episodes (40 ticks, intervention on ticks 10-19)."""
    for i in range(2):
        write_episode(tmp_path, f"demo-{i}", EpisodeSource.DEMO, i, n_ticks=40)
        write_episode(tmp_path, f"coll-{i}", EpisodeSource.COLLECTION, 10 + i, n_ticks=40, intervene=(10, 19))
    write_episode(tmp_path, "eval-0", EpisodeSource.EVALUATION, 99, n_ticks=40)
    return tmp_path


def test_layout_comes_from_the_headers() -> None:
    shapes = {
        "robot0_eef_pos": (3,),
        "robot0_eef_quat": (4,),
        "robot0_gripper_qpos": (2,),
        "robot0_joint_pos": (7,),
        "object-state": (10,),
        "agentview_image": (84, 84, 3),
        "depth": (84, 84),
    }
    layout = resolve_layout(shapes, ModelConfig(image_keys=None))
    assert layout.low_dim_keys == (
        "object-state",
        "robot0_eef_pos",
        "robot0_eef_quat",
        "robot0_gripper_qpos",
        "robot0_joint_pos",
    )
    assert layout.low_dim == 26
    assert layout.image_keys == ("agentview_image",)
    assert resolve_layout(shapes, ModelConfig()).image_keys == ()
    chosen = resolve_layout(shapes, ModelConfig(low_dim_keys=("robot0_eef_pos",)))
    assert chosen.low_dim == 3
    with pytest.raises(ConfigError, match="not recorded"):
        resolve_layout(shapes, ModelConfig(low_dim_keys=("nope",)))
    with pytest.raises(ConfigError, match="expected 1-D"):
        resolve_layout(shapes, ModelConfig(low_dim_keys=("depth",)))


def test_a_crop_larger_than_the_recorded_images_is_refused() -> None:
    """paper-sim crops 116x116: on 84x84 recordings the crop would silently be no crop at all."""
    from policy_worker.config import preset

    shapes = {"robot0_eef_pos": (3,), "agentview_image": (84, 84, 3)}
    with pytest.raises(ConfigError, match="crop 116x116 is larger than 'agentview_image' \\(84x84\\)"):
        resolve_layout(shapes, preset("paper-sim").model)
    assert resolve_layout(shapes, preset("cpu-visual").model).image_keys == ("agentview_image",)  # 76x76
    assert resolve_layout({**shapes, "agentview_image": (128, 128, 3)}, preset("paper-sim").model).image_keys


def test_samples_pad_at_episode_ends(mixed_dir: Path) -> None:
    episodes = load_episodes([mixed_dir])
    assert len(episodes) == 4  # the evaluation episode is not training data
    dataset = EpisodeDataset(episodes, ModelConfig(obs_history=2, horizon=16))
    assert len(dataset) == 160
    first = dataset.batch(np.array([0]))
    episode = episodes[0]
    target = episode.columns["training_target"]
    low = np.concatenate([episode.observation[k] for k in dataset.layout.low_dim_keys], axis=1)
    np.testing.assert_allclose(first["low_dim"][0], low[[0, 0]], rtol=1e-6)  # history padded
    np.testing.assert_allclose(first["actions"][0], target[:16], rtol=1e-6)  # actions[0] at the anchor
    last = dataset.batch(np.array([39]))
    np.testing.assert_allclose(last["low_dim"][0], low[[38, 39]], rtol=1e-6)
    np.testing.assert_allclose(last["actions"][0], np.repeat(target[39:], 16, axis=0), rtol=1e-6)


def test_pools_split_interventions(mixed_dir: Path) -> None:
    dataset = EpisodeDataset.from_dirs([mixed_dir], ModelConfig())
    d_i, d_r_sim = dataset.pools("sim")
    _, d_r_real = dataset.pools("real")
    assert len(d_i) == 20  # 10 intervention ticks in each collection episode
    assert len(d_r_real) == 80  # demos only
    assert len(d_r_sim) == 80 + 60  # demos + autonomous ticks
    assert set(dataset.kinds[d_r_real]) == {AnchorKind.DEMO}
    assert not set(d_i) & set(d_r_sim)


@pytest.mark.parametrize("dr_setting", ["sim", "real"])
def test_iwr_half_of_each_batch_from_interventions(mixed_dir: Path, dr_setting: str) -> None:
    dataset = EpisodeDataset.from_dirs([mixed_dir], ModelConfig())
    d_i, d_r = dataset.pools(dr_setting)
    sampler = BatchSampler(dataset, 64, seed=0, iwr=True, dr_setting=dr_setting)
    kinds = np.concatenate([dataset.kinds[sampler.indices(step)] for step in range(200)])
    share_i = float(np.mean(kinds == AnchorKind.INTERVENTION))
    assert abs(share_i - 0.5) < 0.01
    if dr_setting == "real":
        assert not np.any(kinds == AnchorKind.AUTONOMOUS)
    else:
        # within D_R, demos and autonomous ticks appear in proportion to their counts (80 : 60)
        share_demo = float(np.mean(kinds[kinds != AnchorKind.INTERVENTION] == AnchorKind.DEMO))
        assert abs(share_demo - 80 / 140) < 0.03
    np.testing.assert_array_equal(sampler.indices(7), sampler.indices(7))  # deterministic per step
    assert len(d_i) and len(d_r)


def test_iwr_without_interventions_falls_back(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    write_episode(tmp_path, "demo-0", EpisodeSource.DEMO, 0, n_ticks=30)
    dataset = EpisodeDataset.from_dirs([tmp_path], ModelConfig())
    sampler = BatchSampler(dataset, 32, seed=0, iwr=True, dr_setting="sim")
    assert not sampler.iwr
    assert "IWR requested" in caplog.text
    assert set(dataset.kinds[sampler.indices(0)]) == {AnchorKind.DEMO}
