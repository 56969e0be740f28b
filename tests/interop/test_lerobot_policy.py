"""A small LeRobot DiffusionPolicy, trained a few steps by LeRobot's own training step on an
exported dataset, served by the worker and driving a FakeAdapter station through RemotePolicy.

Skipped when the ``lerobot`` extra is not installed (docs/interop.md, LeRobot).
"""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_episode
from tests.analysis.replay_fixtures import record_episode
from tests.server.fakes import ScriptedPolicy

pytest.importorskip("lerobot")

from policy_worker.lerobot_runtime import import_lerobot
from server.interop.lerobot_export import LeRobotExportConfig, export_lerobot

KEY = "lerobot-policy-key-0123456789"
REPO = "blendagger/fake-reach"


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _train_lerobot_diffusion(root: Path, out: Path, steps: int = 3) -> Path:
    """LeRobot's training step (preprocessor, ``policy.forward`` loss, optimiser) on ``root``."""
    import_lerobot()
    import torch
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.utils import dataset_to_policy_features
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.factory import make_pre_post_processors

    torch.manual_seed(0)
    meta = LeRobotDatasetMetadata(REPO, root=root)
    features = dataset_to_policy_features(meta.features)
    inputs = {
        k: f for k, f in features.items() if k in ("observation.state", "observation.environment_state")
    }
    outputs = {k: f for k, f in features.items() if f.type is FeatureType.ACTION}
    config = DiffusionConfig(
        input_features=inputs,
        output_features=outputs,
        n_obs_steps=2,
        horizon=8,
        n_action_steps=4,
        down_dims=(32, 64),
        diffusion_step_embed_dim=32,
        num_inference_steps=4,
        device="cpu",
    )
    fps = meta.fps
    delta = {"action": [i / fps for i in config.action_delta_indices]}
    delta |= {k: [i / fps for i in config.observation_delta_indices] for k in inputs}
    dataset = LeRobotDataset(REPO, root=root, delta_timestamps=delta)
    pre, post = make_pre_post_processors(config, dataset_stats=dataset.meta.stats)
    policy = DiffusionPolicy(config)
    policy.train()
    optimiser = torch.optim.Adam(policy.parameters(), lr=1e-4)
    loader = torch.utils.data.DataLoader(dataset, batch_size=8, shuffle=True)
    losses = []
    for _, batch in zip(range(steps), loader, strict=False):
        loss, _ = policy.forward(pre(batch))
        loss.backward()
        optimiser.step()
        optimiser.zero_grad()
        losses.append(float(loss.detach()))
    assert len(losses) == steps and np.isfinite(losses).all()
    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    import torch

    torch.set_num_threads(1)
    base = tmp_path_factory.mktemp("lerobot-policy")
    episodes = base / "episodes"
    for seed in range(2):
        policy = ScriptedPolicy(toward_goal=True)
        record_episode(episodes, policy, f"reach-{seed}", n_ticks=40, seed=seed, source=EpisodeSource.DEMO)
    root = base / "dataset"
    export_lerobot(
        LeRobotExportConfig((episodes,), root, repo_id=REPO, environment_state_keys=("object-state",))
    )
    return {"episodes": episodes, "dataset": root, "policy": _train_lerobot_diffusion(root, base / "policy")}


def _observation(policy: Any, n: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {k: rng.normal(size=(n, *s)) for k, s in policy.spec.observation_shapes.items()}


def test_without_an_observation_knn_confidence_is_one_and_says_so(trained: dict[str, Path]) -> None:
    from policy_worker.lerobot_policy import FIXED_CONFIDENCE_WARNING, LeRobotPolicy

    policy = LeRobotPolicy.load(trained["policy"], trained["dataset"])
    assert policy.warning() == FIXED_CONFIDENCE_WARNING
    assert set(policy.spec.observation_shapes) == {
        "robot0_eef_pos",
        "robot0_eef_quat",
        "robot0_gripper_qpos",
        "robot0_joint_pos",
        "object-state",
    }
    assert (policy.spec.obs_history, policy.spec.horizon, policy.spec.action_dim) == (2, 4, 7)
    chunk = policy.infer_stacked(_observation(policy, 1))  # a short history is padded
    assert chunk.actions.shape == (4, 7) and chunk.confidence == 1.0
    assert np.all(np.abs(chunk.actions) <= 1.0) and np.isfinite(chunk.actions).all()
    from policy_worker.errors import ObservationError

    with pytest.raises(ObservationError, match="missing observation key"):
        policy.infer_stacked({"robot0_eef_pos": np.zeros((2, 3))})


def test_the_worker_serves_it_and_it_drives_a_station(trained: dict[str, Path], tmp_path: Path) -> None:
    from policy_worker.client import RemotePolicy
    from policy_worker.lerobot_policy import LeRobotPolicy
    from policy_worker.observation_confidence import ObservationConfidence, beside
    from policy_worker.worker import PolicyWorker, WorkerThread
    from policy_worker.worker_config import WorkerConfig

    ObservationConfidence.from_dirs([trained["episodes"]]).save(beside(trained["policy"]))
    try:
        served = LeRobotPolicy.load(trained["policy"], trained["dataset"])
        assert served.warning() == ""
        port = _free_port()
        config = WorkerConfig(
            trained["policy"],
            port=port,
            api_key=KEY,
            policy_format="lerobot",
            lerobot_dataset=trained["dataset"],
        )
        remote = RemotePolicy(f"ws://127.0.0.1:{port}", api_key=KEY, timeout_s=30.0)
        with WorkerThread(PolicyWorker(config, policy=served)):  # type: ignore[arg-type]
            try:
                assert remote.connect().policy_name == "lerobot-diffusion"
                path = record_episode(tmp_path, remote, "lerobot-drive", n_ticks=24)
            finally:
                remote.close()
    finally:
        import shutil

        shutil.rmtree(beside(trained["policy"]))
    cols = read_episode(path).columns
    assert cols["policy_available"].all()
    assert np.abs(cols["policy_action"]).max() > 0.0 and np.abs(cols["policy_action"]).max() <= 1.0
    confidence = cols["confidence"]
    assert ((confidence >= 0) & (confidence <= 1)).all() and np.unique(confidence).size > 1
    assert np.isfinite(cols["knn_distance"]).all()


def test_the_fixed_confidence_warning_travels_through_the_worker(trained: dict[str, Path]) -> None:
    """Without an observation kNN the worker's metadata carries the policy's warning, and the
    station's RemotePolicy passes it on (the snapshot's ``policy_warning``)."""
    from policy_worker.client import RemotePolicy
    from policy_worker.lerobot_policy import FIXED_CONFIDENCE_WARNING, LeRobotPolicy
    from policy_worker.worker import PolicyWorker, WorkerThread
    from policy_worker.worker_config import WorkerConfig

    served = LeRobotPolicy.load(trained["policy"], trained["dataset"])
    port = _free_port()
    config = WorkerConfig(
        trained["policy"], port=port, api_key=KEY, policy_format="lerobot", lerobot_dataset=trained["dataset"]
    )
    remote = RemotePolicy(f"ws://127.0.0.1:{port}", api_key=KEY, timeout_s=30.0)
    assert remote.warning() == ""  # nothing known before the first connection
    with WorkerThread(PolicyWorker(config, policy=served)):  # type: ignore[arg-type]
        try:
            assert remote.connect().warning == FIXED_CONFIDENCE_WARNING
            assert remote.warning() == FIXED_CONFIDENCE_WARNING
        finally:
            remote.close()
