"""Learning on the synthetic reaching task, fine-tuning with a frozen encoder, resuming."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from policy_worker.checkpoint import load_checkpoint
from policy_worker.config import ModelConfig, TrainConfig
from policy_worker.local_policy import LocalDiffusionPolicy
from policy_worker.training import fine_tune, train_policy
from server.core.episode_format import EpisodeSource
from server.core.policy import Observation
from tests.policy_worker.synthetic import STEP_M, expert_action, expert_chunk, write_episode

# Tolerances: mean absolute error over a predicted 16-step chunk, per DoF group, on held-out
# states of the demo distribution (actions in [-1, 1]), absolute and relative to predicting zeros.
# Measured on the 2-core CI machine after 1200 steps (slow-moving task, gripper ramp over 50 cm):
# translation 0.07 (zeros: 0.23), rotation 0.03 (the expert sends 0: the sampler's noise floor).
TRANSLATION_TOL = 0.12
TRANSLATION_VS_ZEROS = 0.45
ROTATION_TOL = 0.08
GRIPPER_VS_ZEROS = 0.7  # the gripper command is a nonlinear function (distance to the goal)


def test_cpu_small_learns_the_expert(trained) -> None:  # type: ignore[no-untyped-def]
    losses = np.array(trained.losses)
    assert losses[-50:].mean() < 0.1 * losses[:10].mean()
    policy = LocalDiffusionPolicy.from_checkpoint(trained.checkpoint)
    errors, baseline = [], []
    for seed in range(500, 508):  # held-out episodes of the demo distribution
        rng = np.random.default_rng(seed)
        pos, goal = rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.3, 0.3, 3)
        states = [pos]
        for _ in range(40):
            states.append(states[-1] + STEP_M * expert_action(states[-1], goal)[:3])
        for t in range(1, 40, 6):
            history: list[Observation] = [
                {"robot0_eef_pos": states[s], "object-state": goal} for s in (t - 1, t)
            ]
            chunk = policy.infer(history)
            assert chunk.actions.shape == (16, 7)
            expert = expert_chunk(states[t], goal)
            errors.append(np.abs(chunk.actions - expert).mean(axis=0))
            baseline.append(np.abs(expert).mean(axis=0))
    err, zeros = np.mean(errors, axis=0), np.mean(baseline, axis=0)
    assert err[:3].mean() < TRANSLATION_TOL, (err, zeros)
    assert err[:3].mean() < TRANSLATION_VS_ZEROS * zeros[:3].mean(), (err, zeros)
    assert err[3:6].mean() < ROTATION_TOL, (err, zeros)
    assert err[6] < GRIPPER_VS_ZEROS * zeros[6], (err, zeros)
    # a training observation is in-distribution, a far-away one is not
    assert policy.confidence({"robot0_eef_pos": states[5], "object-state": goal}) > 0.5
    assert policy.confidence({"robot0_eef_pos": np.full(3, 5.0), "object-state": np.full(3, -5.0)}) < 0.05


TINY_IMAGE_MODEL = ModelConfig(
    down_dims=(16, 32),
    step_embed_dim=16,
    image_keys=None,
    low_dim_hidden=16,
    low_dim_features=8,
    resnet_widths=(8, 8, 8, 8),
    crop_hw=(14, 14),
)


def test_fine_tune_keeps_the_visual_encoder_bit_identical(tmp_path: Path) -> None:
    demos, rounds = tmp_path / "demos", tmp_path / "round1"
    for i in range(3):
        write_episode(demos, f"demo-{i}", EpisodeSource.DEMO, i, n_ticks=20, image_hw=16)
        write_episode(rounds, f"coll-{i}", EpisodeSource.COLLECTION, 10 + i, 20, (5, 12), image_hw=16)
    base = train_policy(
        TrainConfig(
            data_dirs=(demos,),
            output_dir=tmp_path / "base",
            model=TINY_IMAGE_MODEL,
            batch_size=8,
            num_steps=3,
            progress=False,
        )
    )
    tuned = fine_tune(base, (demos, rounds), tmp_path / "tuned", num_steps=3, batch_size=8, progress=False)
    before, after = load_checkpoint(base), load_checkpoint(tuned)
    assert after.info["iwr"] and after.info["d_i"] == 3 * 8
    assert after.info["base_checkpoint_id"] == before.checkpoint_id
    cams_before = dict(before.model.encoder.cameras.named_parameters())
    cams_after = dict(after.model.encoder.cameras.named_parameters())
    assert cams_before and cams_before.keys() == cams_after.keys()
    for name, value in cams_before.items():
        assert torch.equal(value, cams_after[name]), name
    unet_changed = any(
        not torch.equal(a, b)
        for a, b in zip(before.model.unet.parameters(), after.model.unet.parameters(), strict=True)
    )
    assert unet_changed
    assert after.knn.calibration.size == 6 * 20  # the index was rebuilt on the aggregated data


def test_resume_continues_exactly(tmp_path: Path, demo_dir: Path) -> None:
    def config(out: Path, steps: int, resume: bool = False) -> TrainConfig:
        return TrainConfig(
            data_dirs=(demo_dir,),
            output_dir=out,
            model=ModelConfig(down_dims=(16, 32), step_embed_dim=16),
            batch_size=16,
            num_steps=steps,
            warmup_steps=2,
            resume=resume,
            progress=False,
        )

    straight = load_checkpoint(train_policy(config(tmp_path / "a", 12)))
    train_policy(config(tmp_path / "b", 6))
    resumed = load_checkpoint(train_policy(config(tmp_path / "b", 12, resume=True)))
    for (name, a), b in zip(
        straight.model.state_dict().items(), resumed.model.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b), name


def test_invalid_config_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="valid: adam, adamw"):
        TrainConfig(data_dirs=(tmp_path,), output_dir=tmp_path, optimizer="sgd")
    with pytest.raises(ValueError, match="valid: sim, real"):
        TrainConfig(data_dirs=(tmp_path,), output_dir=tmp_path, dr_setting="lab")
