"""Episodes recorded through the real MuJoCo station, exported and read by robomimic itself.

robomimic's ``SequenceDataset`` opens the export (same shapes and values as the episodes, the
train/valid masks), robomimic's ``EnvUtils`` builds the robosuite environment from the file's
``env_args`` and ``reset_to`` replays a recorded state; the file imports back as demonstrations
that ``blendagger train`` trains on.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np
import pytest

pytest.importorskip("robosuite")
pytest.importorskip("robomimic")
os.environ.setdefault("MUJOCO_GL", "egl")

from policy_worker.checkpoint import read_checkpoint_config
from robot_adapters.expert_registry import make_expert
from robot_adapters.mujoco_sim import LOW_DIM_KEYS, MujocoAdapter, MujocoConfig
from server.cli.main import main
from server.core.episode_columns import SIM_STATE_COLUMN
from server.core.episode_format import Episode, EpisodeSource
from server.core.episode_metadata import IMPORTED_FROM, SIM_ENV
from server.core.episode_reader import read_episode
from server.interop.robomimic_compat import env_meta_from_file, env_utils
from server.interop.robomimic_hdf5 import robomimic_obs_key
from server.interop.robomimic_import import import_robomimic
from server.station.settings import BrokerConfig, LoopConfig, StationConfig
from server.station.station import Station

N_EPISODES = 3
MAX_TICKS = 25
ROBOMIMIC_KEYS = tuple(robomimic_obs_key(k) for k in LOW_DIM_KEYS)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, list[Episode]]]:
    """Three Lift episodes (25 ticks each) through the station's control loop and recorder."""
    root = tmp_path_factory.mktemp("robomimic")
    adapter = MujocoAdapter(MujocoConfig(task="lift"))
    adapter.connect()
    config = StationConfig(
        loop=LoopConfig(realtime=False),
        broker=BrokerConfig(synchronous=True, replan_every=1),
        recorder_dir=root / "episodes",
    )
    paths = []
    with Station(config, adapter, make_expert(adapter)) as station:
        for i in range(N_EPISODES):
            summary = station.run_episode(
                episode_id=f"lift-{i}",
                task="lift",
                seed=i,
                source=EpisodeSource.DEMO if i < 2 else EpisodeSource.COLLECTION,
                metadata={},
                max_ticks=MAX_TICKS,
            )
            paths.append(summary.path)
    yield root, [read_episode(p) for p in paths]


@pytest.fixture(scope="module")
def exported(recorded: tuple[Path, list[Episode]]) -> Path:
    root, _ = recorded
    out = root / "lift.hdf5"
    assert main(["export-robomimic", str(root / "episodes"), "--out", str(out), "--valid-ratio", "0.34"]) == 0
    return out


def test_the_station_records_simulator_states_and_the_model(recorded: tuple[Path, list[Episode]]) -> None:
    _, episodes = recorded
    for episode in episodes:
        header = episode.header
        states = episode.columns[SIM_STATE_COLUMN]
        assert header.sim_state_dim > 0 and states.shape == (episode.n_ticks, header.sim_state_dim)
        assert header.sim_model_xml.startswith("<mujoco") and header.metadata[SIM_ENV]["env_name"] == "Lift"
        # state = [time, qpos, qvel]: simulated time advances one control period per tick
        np.testing.assert_allclose(np.diff(states[:, 0]), 1 / header.control_rate_hz, atol=0.003)
        assert np.abs(np.diff(states[:, 1:], axis=0)).max() > 1e-3  # the robot moved


def test_robomimic_sequence_dataset_reads_the_export(
    recorded: tuple[Path, list[Episode]], exported: Path
) -> None:
    import robomimic.utils.obs_utils as ObsUtils
    from robomimic.utils.dataset import SequenceDataset

    _, episodes = recorded
    ObsUtils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": list(ROBOMIMIC_KEYS), "rgb": []}})
    dataset = SequenceDataset(
        hdf5_path=str(exported),
        obs_keys=ROBOMIMIC_KEYS,
        dataset_keys=("actions", "rewards", "dones"),
        seq_length=1,
        hdf5_cache_mode=None,
        hdf5_use_swmr=False,
    )
    assert dataset.n_demos == N_EPISODES and len(dataset) == sum(e.n_ticks for e in episodes)
    for number, episode in enumerate(episodes):
        start = dataset._demo_id_to_start_indices[f"demo_{number}"]
        for t in (0, episode.n_ticks // 2, episode.n_ticks - 1):
            item = dataset[start + t]
            np.testing.assert_allclose(item["actions"][0], episode.columns["training_target"][t], rtol=1e-6)
            for key in LOW_DIM_KEYS:
                value = item["obs"][robomimic_obs_key(key)]
                assert value.shape == (1, *episode.header.observation_shapes[key])
                np.testing.assert_allclose(value[0], episode.observation[key][t], rtol=1e-6)
    with h5py.File(exported) as file:
        train = {n.decode() for n in file["mask/train"][()]}
        valid = {n.decode() for n in file["mask/valid"][()]}
    assert train and valid and not train & valid and train | valid == {f"demo_{i}" for i in range(N_EPISODES)}
    split = [
        SequenceDataset(
            hdf5_path=str(exported),
            obs_keys=ROBOMIMIC_KEYS,
            dataset_keys=("actions",),
            filter_by_attribute=name,
            hdf5_use_swmr=False,
        ).n_demos
        for name in ("train", "valid")
    ]
    assert split == [len(train), len(valid)]


def test_robomimic_builds_the_env_from_the_file_and_replays_a_state(
    recorded: tuple[Path, list[Episode]], exported: Path
) -> None:
    import robomimic.utils.obs_utils as ObsUtils

    _, episodes = recorded
    env_meta = env_meta_from_file(exported)
    assert env_meta["type"] == 1 and env_meta["env_name"] == "Lift"  # robomimic's EnvType.ROBOSUITE_TYPE
    ObsUtils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": list(ROBOMIMIC_KEYS), "rgb": []}})
    env = env_utils().create_env_from_metadata(env_meta=env_meta)
    with h5py.File(exported) as file:
        demo = file["data/demo_1"]
        states, model = demo["states"][()], demo.attrs["model_file"]
        recorded_obs = {k: demo[f"obs/{k}"][()] for k in ROBOMIMIC_KEYS}
    episode = episodes[1]
    np.testing.assert_array_equal(states, episode.columns[SIM_STATE_COLUMN])
    assert model == episode.header.sim_model_xml
    moving = np.concatenate([recorded_obs["robot0_eef_pos"], recorded_obs["robot0_joint_pos"]], axis=1)
    for t in (0, episode.n_ticks // 2, episode.n_ticks - 1):
        obs = env.reset_to({"model": model, "states": states[t]})
        np.testing.assert_array_equal(env.get_state()["states"], states[t])
        for key in ROBOMIMIC_KEYS:
            # robosuite samples its observables inside a control step (at 30 Hz on a 2 ms physics
            # step, its sampling phase drifts): the policy saw the scene up to one tick earlier
            step = np.abs(np.diff(recorded_obs[key], axis=0)).max(axis=0)
            assert np.all(np.abs(obs[key] - recorded_obs[key][t]) <= step + 1e-3), key
        replayed = np.concatenate([obs["robot0_eef_pos"], obs["robot0_joint_pos"]])
        distances = np.linalg.norm(moving - replayed, axis=1)
        assert abs(int(np.argmin(distances)) - t) <= 1  # the state is this tick's, not another's


def test_the_export_imports_back_as_demos_and_trains(
    recorded: tuple[Path, list[Episode]], exported: Path, tmp_path: Path
) -> None:
    _, episodes = recorded
    out = tmp_path / "imported"
    assert main(["import-robomimic", str(exported), "--out", str(out)]) == 0
    imported = [
        read_episode(p) for p in sorted(out.glob("*.episode"), key=lambda p: int(p.stem.split("_")[-1]))
    ]
    assert len(imported) == N_EPISODES
    for original, back in zip(episodes, imported, strict=True):
        assert back.header.source is EpisodeSource.DEMO and back.header.task == "lift"
        assert back.header.control_rate_hz == original.header.control_rate_hz
        assert back.header.metadata[IMPORTED_FROM].startswith("robomimic:lift.hdf5#demo_")
        assert back.header.metadata[SIM_ENV] == json.loads(json.dumps(original.header.metadata[SIM_ENV]))
        np.testing.assert_array_equal(back.columns["training_target"], original.columns["training_target"])
        np.testing.assert_array_equal(back.columns[SIM_STATE_COLUMN], original.columns[SIM_STATE_COLUMN])
        assert back.header.sim_model_xml == original.header.sim_model_xml
        for key in LOW_DIM_KEYS:
            np.testing.assert_array_equal(back.observation[key], original.observation[key])
    ckpt = tmp_path / "ckpt"
    common = ["--num-steps", "1", "--batch-size", "4", "--no-progress", "--torch-threads", "1"]
    assert main(["train", "--data-dirs", str(out), "--output-dir", str(ckpt), *common]) == 0
    info = read_checkpoint_config(ckpt)["info"]
    assert info["steps"] == 1 and info["samples"] == sum(e.n_ticks for e in episodes)  # every tick a demo
    assert np.isfinite(info["final_loss"])
    with pytest.raises(ValueError, match="already holds"):
        import_robomimic(exported, out)  # never replaces episodes
