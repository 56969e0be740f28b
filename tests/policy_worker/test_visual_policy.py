"""The visual policy end to end: rendered camera demos -> ``blendagger train --preset cpu-visual``
-> an in-process policy that infers chunks from images, with the kNN confidence on the visual
encoder's embedding; and the device flag (``--device cuda``) failing clearly without CUDA."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from policy_worker.config import PRESETS, TrainConfig, preset
from policy_worker.dataset import EpisodeDataset
from policy_worker.errors import ConfigError
from policy_worker.local_policy import LocalDiffusionPolicy
from server.core.episode_reader import iter_episodes
from tests.policy_worker.visual import IMAGE_KEYS, IMAGE_PX

pytestmark = pytest.mark.slow  # rendering the demonstrations on a CPU takes ~30 s

Obs = dict[str, npt.NDArray[Any]]


def _observations(demo_dir: Path, keys: list[str], ticks: tuple[int, ...]) -> list[Obs]:
    episode = next(iter_episodes(demo_dir))
    return [{k: episode.observation[k][t] for k in keys} for t in ticks]


def test_demos_record_both_cameras_and_the_dataset_reads_them_back(visual_demo_dir: Path) -> None:
    episodes = list(iter_episodes(visual_demo_dir))
    assert len(episodes) == 2
    for episode in episodes:
        for key in IMAGE_KEYS:
            assert episode.header.observation_shapes[key] == (IMAGE_PX, IMAGE_PX, 3)
            images = episode.observation[key]
            assert images.dtype == np.uint8 and images.shape == (episode.n_ticks, IMAGE_PX, IMAGE_PX, 3)
            assert images.std() > 5.0  # a rendered scene, not a blank buffer
            assert not np.array_equal(images[0], images[-1])  # the scene changes over the episode
        assert not np.array_equal(episode.observation[IMAGE_KEYS[0]], episode.observation[IMAGE_KEYS[1]])
    dataset = EpisodeDataset.from_dirs((visual_demo_dir,), preset("cpu-visual").model)
    assert dataset.layout.image_keys == tuple(sorted(IMAGE_KEYS))
    for key in IMAGE_KEYS:
        recorded = np.concatenate([e.observation[key] for e in episodes])
        assert np.array_equal(dataset.images[key], recorded)


def test_a_trained_visual_checkpoint_infers_a_chunk(visual_checkpoint: Path, visual_demo_dir: Path) -> None:
    policy = LocalDiffusionPolicy.from_checkpoint(visual_checkpoint)
    spec = policy.spec
    assert policy.checkpoint.info["preset"] == "cpu-visual"
    for key in IMAGE_KEYS:
        assert spec.observation_shapes[key] == (IMAGE_PX, IMAGE_PX, 3)
    history = _observations(visual_demo_dir, list(spec.observation_shapes), (10, 11))
    chunk = policy.infer(history)
    assert chunk.actions.shape == (spec.horizon, spec.action_dim) == (16, 7)
    assert np.isfinite(chunk.actions).all() and np.abs(chunk.actions).max() <= 1.0
    assert 0.0 <= chunk.confidence <= 1.0
    assert {"encode_ms", "denoise_ms", "knn_ms", "total_ms"} <= set(chunk.timings_ms)
    wrong = dict(history[-1], agentview_image=np.zeros((64, 64, 3), np.uint8))
    with pytest.raises(ValueError, match="agentview_image"):
        policy.infer([wrong])


def test_knn_confidence_is_on_the_visual_embedding(visual_checkpoint: Path, visual_demo_dir: Path) -> None:
    """The kNN index holds what the U-Net conditions on per step: low-dim features and both
    cameras' features, so a camera alone can make an observation unfamiliar."""
    policy = LocalDiffusionPolicy.from_checkpoint(visual_checkpoint)
    model, knn = policy.checkpoint.model, policy.checkpoint.knn
    widths = PRESETS["cpu-visual"].model
    assert knn.calibration.dim == model.encoder.out_features
    assert knn.calibration.dim == widths.low_dim_features + len(IMAGE_KEYS) * widths.resnet_widths[-1]
    rng = np.random.default_rng(0)
    perturbed: list[float] = []
    for seen in _observations(visual_demo_dir, list(policy.spec.observation_shapes), (0, 20, 40, 60, 80)):
        familiar = policy.confidence(seen)
        assert familiar >= 0.9, familiar
        noise = dict(seen, agentview_image=rng.integers(0, 256, seen["agentview_image"].shape, np.uint8))
        darker = dict(seen, agentview_image=seen["agentview_image"] // 3)  # the scene in dim light
        for changed in (noise, darker):  # same proprioception and wrist view, another picture
            perturbed.append(policy.confidence(changed))
            assert perturbed[-1] < familiar
    assert np.mean(perturbed) <= 0.25, perturbed


def test_cuda_without_cuda_is_one_clear_error(quick_checkpoints: tuple[Path, Path], tmp_path: Path) -> None:
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA (tests/policy_worker/test_visual_policy.py::test_serves_on_cuda)")
    with pytest.raises(ConfigError, match="CUDA is not available"):
        LocalDiffusionPolicy.from_checkpoint(quick_checkpoints[0], device="cuda")
    with pytest.raises(ConfigError, match="valid: cpu, cuda, cuda:N"):
        LocalDiffusionPolicy.from_checkpoint(quick_checkpoints[0], device="gpu0")
    with pytest.raises(ValueError, match="valid: cpu, cuda, cuda:N"):
        TrainConfig(data_dirs=(tmp_path,), output_dir=tmp_path, device="cuda0")


def test_worker_and_train_commands_refuse_cuda_without_it(
    quick_checkpoints: tuple[Path, Path], demo_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import torch

    from policy_worker.cli import train_main, worker_main

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    argv = ["--checkpoint", str(quick_checkpoints[0]), "--device", "cuda", "--host", "0.0.0.0"]
    assert worker_main([*argv, "--api-key", "a-long-enough-key-for-the-test"]) == 2
    assert "CUDA is not available" in capsys.readouterr().err
    train = ["--data-dirs", str(demo_dir), "--output-dir", str(tmp_path / "ckpt"), "--device", "cuda"]
    assert train_main([*train, "--num-steps", "1", "--no-progress"]) == 2
    assert "CUDA is not available" in capsys.readouterr().err
    assert not (tmp_path / "ckpt").exists()  # stopped before anything was written


@pytest.mark.gpu
def test_serves_on_cuda(visual_checkpoint: Path, visual_demo_dir: Path) -> None:
    """Run with ``pytest -m gpu`` on a machine with CUDA."""
    policy = LocalDiffusionPolicy.from_checkpoint(visual_checkpoint, device="cuda")
    history = _observations(visual_demo_dir, list(policy.spec.observation_shapes), (10, 11))
    chunk = policy.infer(history)
    assert chunk.actions.shape == (16, 7) and np.isfinite(chunk.actions).all()
    assert 0.0 <= chunk.confidence <= 1.0
