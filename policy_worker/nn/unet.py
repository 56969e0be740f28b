"""1-D temporal convolutional U-Net with FiLM conditioning (Chi et al., diffusion policy).

Follows ``diffusion_policy/model/diffusion/conditional_unet1d.py``: residual blocks of two
Conv1d-GroupNorm-Mish layers whose features are scaled and shifted (FiLM) by a linear map of the
condition (diffusion-step embedding concatenated with the observation features).
"""

from __future__ import annotations

import itertools
import math
import typing

import torch
from torch import nn


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B,) -> (B, dim)
        half = self.dim // 2
        scale = math.log(10000) / max(half - 1, 1)
        freqs = torch.exp(torch.arange(half, device=x.device, dtype=torch.float32) * -scale)
        angles = x.float()[:, None] * freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(in_ch, out_ch, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_ch),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.block(x)
        return out


class ConditionalResidualBlock1D(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(
            [
                Conv1dBlock(in_ch, out_ch, kernel_size, n_groups),
                Conv1dBlock(out_ch, out_ch, kernel_size, n_groups),
            ]
        )
        self.out_ch = out_ch
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_ch))  # FiLM scale, bias
        self.residual = nn.Conv1d(in_ch, out_ch, 1) if in_ch != out_ch else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.blocks[0](x)  # (B, out, T)
        film = self.cond_encoder(cond).reshape(cond.shape[0], 2, self.out_ch, 1)
        out = film[:, 0] * out + film[:, 1]
        out = self.blocks[1](out)
        result: torch.Tensor = out + self.residual(x)
        return result


class ConditionalUnet1D(nn.Module):
    """Predicts the diffusion noise of an action chunk (B, T_p, A) given a global condition."""

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        step_embed_dim: int,
        down_dims: tuple[int, ...],
        kernel_size: int,
        n_groups: int,
    ) -> None:
        super().__init__()
        dims = (input_dim, *down_dims)
        self.step_encoder = nn.Sequential(
            SinusoidalPosEmb(step_embed_dim),
            nn.Linear(step_embed_dim, step_embed_dim * 4),
            nn.Mish(),
            nn.Linear(step_embed_dim * 4, step_embed_dim),
        )
        cond_dim = step_embed_dim + global_cond_dim

        def block(i: int, o: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(i, o, cond_dim, kernel_size, n_groups)

        pairs = list(itertools.pairwise(dims))
        self.down = nn.ModuleList()
        for level, (i, o) in enumerate(pairs):
            last = level == len(pairs) - 1
            down: nn.Module = nn.Identity() if last else nn.Conv1d(o, o, 3, stride=2, padding=1)
            self.down.append(nn.ModuleList([block(i, o), block(o, o), down]))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([block(mid, mid), block(mid, mid)])
        self.up = nn.ModuleList()
        for i, o in reversed(pairs[1:]):  # every up level upsamples, as in Chi et al.'s code
            up = nn.ConvTranspose1d(i, i, 4, stride=2, padding=1)
            self.up.append(nn.ModuleList([block(o * 2, i), block(i, i), up]))
        start = down_dims[0]
        self.final = nn.Sequential(
            Conv1dBlock(start, start, kernel_size, n_groups), nn.Conv1d(start, input_dim, 1)
        )

    def forward(
        self, sample: torch.Tensor, timestep: torch.Tensor, global_cond: torch.Tensor
    ) -> torch.Tensor:
        """``sample`` (B, T_p, A), ``timestep`` (B,), ``global_cond`` (B, C) -> (B, T_p, A)."""
        x = sample.transpose(1, 2)  # (B, A, T_p)
        cond = torch.cat([self.step_encoder(timestep), global_cond], dim=-1)
        skips = []
        for level in self.down:
            res1, res2, down = typing.cast(nn.ModuleList, level)
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = down(x)
        for res in self.mid:
            x = res(x, cond)
        for level in self.up:
            res1, res2, up = typing.cast(nn.ModuleList, level)
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(res2(res1(x, cond), cond))
        out: torch.Tensor = self.final(x)
        return out.transpose(1, 2)
