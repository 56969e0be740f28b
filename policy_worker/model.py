"""The diffusion policy: observation encoder, conditional U-Net, DDPM training, DDIM sampling.

Observations are encoded per time step (low-dim MLP on normalised state, one ResNet-18 per
camera); the T_o step features are concatenated into the U-Net's global condition. The same
per-step feature of the newest observation is the embedding used by the kNN uncertainty.
Schedulers are diffusers' ``DDPMScheduler`` (training, 100 steps, squared-cosine betas,
epsilon prediction) and ``DDIMScheduler`` (inference, 16 steps, eta 0).
"""

from __future__ import annotations

import copy
from typing import Any

import torch
from diffusers import DDIMScheduler, DDPMScheduler
from torch import nn
from torch.nn import functional

from policy_worker.config import ModelConfig
from policy_worker.dataset import ObservationLayout
from policy_worker.nn.resnet import ResNet18GroupNorm
from policy_worker.nn.unet import ConditionalUnet1D
from policy_worker.normalization import Normalization

Batch = dict[str, torch.Tensor]


def _scheduler_kwargs(config: ModelConfig) -> dict[str, object]:
    return {
        "num_train_timesteps": config.num_train_timesteps,
        "beta_schedule": "squaredcos_cap_v2",
        "clip_sample": True,
        "prediction_type": "epsilon",
    }


class ObservationEncoder(nn.Module):
    """Per-step features: (B, T, D) low-dim and (B, T, H, W, 3) uint8 images -> (B, T, F)."""

    def __init__(self, layout: ObservationLayout, config: ModelConfig) -> None:
        super().__init__()
        self.layout = layout
        self.crop_hw = config.crop_hw
        self.low_dim: nn.Module | None = None
        features = 0
        if layout.low_dim:
            self.low_dim = nn.Sequential(
                nn.Linear(layout.low_dim, config.low_dim_hidden),
                nn.Mish(),
                nn.Linear(config.low_dim_hidden, config.low_dim_features),
            )
            features += config.low_dim_features
        self.cameras = nn.ModuleList([ResNet18GroupNorm(config.resnet_widths) for _ in layout.image_keys])
        features += config.resnet_widths[-1] * len(layout.image_keys)
        self.out_features = features

    def visual_parameters(self) -> list[nn.Parameter]:
        return list(self.cameras.parameters())

    def _crop(self, images: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        if self.crop_hw is None:
            return images
        h, w = images.shape[-2:]
        ch, cw = min(self.crop_hw[0], h), min(self.crop_hw[1], w)
        if self.training:
            device = generator.device if generator is not None else None
            top = int(torch.randint(0, h - ch + 1, (1,), generator=generator, device=device))
            left = int(torch.randint(0, w - cw + 1, (1,), generator=generator, device=device))
        else:
            top, left = (h - ch) // 2, (w - cw) // 2
        return images[..., top : top + ch, left : left + cw]

    def forward(self, batch: Batch, generator: torch.Generator | None = None) -> torch.Tensor:
        parts = []
        lead: tuple[int, ...] = ()
        if self.low_dim is not None:
            low = batch["low_dim"]  # (..., D), already normalised
            lead = tuple(low.shape[:-1])
            parts.append(self.low_dim(low))
        for key, camera in zip(self.layout.image_keys, self.cameras, strict=True):
            images = batch[f"image/{key}"]  # (..., H, W, 3) uint8
            lead = tuple(images.shape[:-3])
            x = images.reshape(-1, *images.shape[-3:]).permute(0, 3, 1, 2).float() / 255.0
            parts.append(camera(self._crop(x, generator)).reshape(*lead, -1))
        return torch.cat(parts, dim=-1)


class DiffusionPolicyModel(nn.Module):
    """``forward`` is the training loss (so DDP can wrap it); ``sample`` draws action chunks."""

    low_centre: torch.Tensor  # buffers: per-dimension normalisation
    low_half_range: torch.Tensor
    action_centre: torch.Tensor
    action_half_range: torch.Tensor

    def __init__(self, layout: ObservationLayout, config: ModelConfig, normalization: Normalization) -> None:
        super().__init__()
        self.config = config
        self.layout = layout
        self.encoder = ObservationEncoder(layout, config)
        self.unet = ConditionalUnet1D(
            config.action_dim,
            self.encoder.out_features * config.obs_history,
            config.step_embed_dim,
            config.down_dims,
            config.kernel_size,
            config.n_groups,
        )
        for name, value in (
            ("low_centre", normalization.low_dim.centre),
            ("low_half_range", normalization.low_dim.half_range),
            ("action_centre", normalization.action.centre),
            ("action_half_range", normalization.action.half_range),
        ):
            self.register_buffer(name, torch.as_tensor(value, dtype=torch.float32))
        ddpm: Any = DDPMScheduler  # diffusers is untyped
        ddim: Any = DDIMScheduler
        self.train_scheduler: Any = ddpm(**_scheduler_kwargs(config))
        self.infer_scheduler: Any = ddim(**_scheduler_kwargs(config), set_alpha_to_one=True)
        self.infer_scheduler.set_timesteps(config.num_inference_steps)

    def normalize_obs(self, batch: Batch) -> Batch:
        out = dict(batch)
        if "low_dim" in batch:
            out["low_dim"] = (batch["low_dim"] - self.low_centre) / self.low_half_range
        return out

    def embed(self, batch: Batch) -> torch.Tensor:
        """Raw observations (..., D) / (..., H, W, 3) -> per-step features (..., F) for the kNN."""
        out: torch.Tensor = self.encoder(self.normalize_obs(batch))
        return out

    def condition(self, batch: Batch, generator: torch.Generator | None = None) -> torch.Tensor:
        """Raw observation histories (B, T_o, ...) -> global condition (B, T_o * F)."""
        features: torch.Tensor = self.encoder(self.normalize_obs(batch), generator)
        return features.flatten(1)

    def forward(self, batch: Batch, generator: torch.Generator | None = None) -> torch.Tensor:
        """The DDPM denoising loss (MSE on the noise) for raw ``batch['actions']`` (B, T_p, A)."""
        cond = self.condition(batch, generator)
        actions = (batch["actions"] - self.action_centre) / self.action_half_range
        noise = torch.randn(actions.shape, generator=generator, device=actions.device)
        steps = torch.randint(
            0,
            self.config.num_train_timesteps,
            (actions.shape[0],),
            generator=generator,
            device=actions.device,
        )
        noisy = self.train_scheduler.add_noise(actions, noise, steps)
        return functional.mse_loss(self.unet(noisy, steps, cond), noise)

    @torch.no_grad()
    def sample(self, batch: Batch, generator: torch.Generator | None = None) -> torch.Tensor:
        """Raw observation histories (B, T_o, ...) -> raw action chunks (B, T_p, A)."""
        return self.sample_from_features(self.encoder(self.normalize_obs(batch)), generator)

    @torch.no_grad()
    def sample_from_features(
        self, features: torch.Tensor, generator: torch.Generator | None = None, unet: Any = None
    ) -> torch.Tensor:
        """Per-step features (B, T_o, F) -> raw action chunks (B, T_p, A) by DDIM (eta 0).

        ``unet``: a stand-in for ``self.unet`` with the same call signature (a traced copy).
        """
        cond = features.flatten(1)
        shape = (cond.shape[0], self.config.horizon, self.config.action_dim)
        x = torch.randn(shape, generator=generator).to(cond.device)
        scheduler = self.infer_scheduler
        denoiser = unet if unet is not None else self.unet  # e.g. a traced copy
        for t in scheduler.timesteps:
            eps = denoiser(x, t.expand(shape[0]).to(cond.device), cond)
            x = scheduler.step(eps, t, x).prev_sample
        return x * self.action_half_range + self.action_centre


class Ema:
    """Exponential moving average of the trainable weights (frozen ones are copied, untouched).

    decay = min(max_decay, (1 + step) / (10 + step)), a warm-up as in robomimic/diffusion policy.
    """

    def __init__(self, model: DiffusionPolicyModel, max_decay: float) -> None:
        self.model: DiffusionPolicyModel = copy.deepcopy(model).eval()
        self.model.requires_grad_(False)
        self.max_decay = max_decay

    @torch.no_grad()
    def update(self, model: nn.Module, step: int) -> None:
        decay = min(self.max_decay, (1.0 + step) / (10.0 + step))
        for shadow, param in zip(self.model.parameters(), model.parameters(), strict=True):
            if param.requires_grad:
                shadow.mul_(decay).add_(param.detach(), alpha=1.0 - decay)
        for shadow_buf, buf in zip(self.model.buffers(), model.buffers(), strict=True):
            shadow_buf.copy_(buf)
