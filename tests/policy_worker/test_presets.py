"""The presets against the paper's hyperparameter table (blendagger.tex, Table "Policy architecture
and training hyperparameters"), and the CPU visual preset's size."""

from __future__ import annotations

import pytest

from policy_worker.config import PRESETS, ModelConfig
from policy_worker.errors import ConfigError

# column: (T_o, crop, base optimiser, base lr, base schedule, base batch, fine-tune batch, epochs)
PAPER_TABLE = {
    "paper-sim": (2, (116, 116), "adam", 1e-4, "constant", 128, 512, 150),
    "paper-real": (3, (112, 112), "adamw", 5e-4, "cosine", 512, 512, 500),
}


@pytest.mark.parametrize("name", sorted(PAPER_TABLE))
def test_paper_presets_are_the_papers_table(name: str) -> None:
    t_o, crop, optimizer, lr, schedule, batch, ft_batch, ft_epochs = PAPER_TABLE[name]
    chosen = PRESETS[name]
    model = chosen.model
    assert (model.obs_history, model.crop_hw) == (t_o, crop)
    assert (model.horizon, model.n_action_steps) == (16, 8)  # T_p, T_a
    assert (model.num_train_timesteps, model.num_inference_steps) == (100, 16)
    assert model.image_keys is None  # every recorded camera, a ResNet-18 each
    assert model.resnet_widths == (64, 128, 256, 512)
    assert (chosen.base_optimizer, chosen.base_lr, chosen.base_schedule) == (optimizer, lr, schedule)
    assert (chosen.base_batch_size, chosen.finetune_batch_size, chosen.finetune_epochs) == (
        batch,
        ft_batch,
        ft_epochs,
    )
    assert chosen.finetune_lr == 1e-4  # AdamW, constant with warmup: policy_worker.config.fine_tune_values


def test_cpu_visual_is_a_narrow_resnet_on_every_camera() -> None:
    model = PRESETS["cpu-visual"].model
    assert model.image_keys is None and model.resnet_widths == (16, 32, 64, 128)
    assert model.crop_hw == (76, 76)  # robomimic's crop of 84x84 images
    assert PRESETS["cpu-visual"].base_batch_size <= 64
    with pytest.raises(ConfigError, match="crop_hw"):
        ModelConfig(crop_hw=(0, 76))
