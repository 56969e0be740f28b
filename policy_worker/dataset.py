"""Training samples from recorded episodes, and the IWR batch sampler (numpy only, torch-free).

A sample is anchored at one tick t of one episode: the observation history (t - T_o + 1 ... t)
and the chunk of recorded ``training_target`` actions (t ... t + T_p - 1), so ``actions[0]`` is
the action for the newest observation's tick (as in ``server.core.protocol.InferReply``). As in Chi
et al.'s diffusion policy, indices before the episode start repeat the first tick and indices
after its end repeat the last one.

Each anchor is labelled by where it came from: a base demonstration (``EpisodeSource.DEMO``),
an intervention tick of a collection episode (any DoF group intervening: D_I), or an autonomous
tick of a collection episode. Histories and chunks are taken from the whole episode, so a chunk
anchored just before an intervention ends sees the actions recorded after it. Ticks where the
robot was held (``holding``) are never anchors. Evaluation episodes are not training data.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from policy_worker.config import DR_SETTINGS, ModelConfig
from policy_worker.errors import ConfigError, DatasetError
from server.core.episode_format import Episode, EpisodeHeader, EpisodeSource
from server.core.episode_reader import iter_episodes

log = logging.getLogger(__name__)
Array = npt.NDArray[Any]


class AnchorKind(enum.IntEnum):
    DEMO = 0
    INTERVENTION = 1  # D_I
    AUTONOMOUS = 2  # a collection tick without intervention


@dataclass(frozen=True)
class ObservationLayout:
    """Which observation keys the policy reads, and their shapes (from the episode headers)."""

    low_dim_keys: tuple[str, ...]
    low_dim_sizes: tuple[int, ...]
    image_keys: tuple[str, ...]
    image_shapes: tuple[tuple[int, int, int], ...]  # (H, W, 3) each

    @property
    def low_dim(self) -> int:
        return int(sum(self.low_dim_sizes))

    @property
    def shapes(self) -> dict[str, tuple[int, ...]]:
        low = {k: (n,) for k, n in zip(self.low_dim_keys, self.low_dim_sizes, strict=True)}
        return low | dict(zip(self.image_keys, self.image_shapes, strict=True))

    def to_json(self) -> dict[str, Any]:
        return {"shapes": {k: list(v) for k, v in self.shapes.items()}, "image_keys": list(self.image_keys)}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ObservationLayout:
        shapes = {k: tuple(v) for k, v in data["shapes"].items()}
        images = tuple(data["image_keys"])
        low = tuple(k for k in shapes if k not in images)
        return cls(
            low,
            tuple(shapes[k][0] for k in low),
            images,
            tuple(shapes[k] for k in images),
        )


def resolve_layout(shapes: dict[str, tuple[int, ...]], model: ModelConfig) -> ObservationLayout:
    """Choose keys: 1-D keys for low-dim (or ``model.low_dim_keys``), (H, W, 3) keys for images."""
    if model.low_dim_keys is None:
        low = tuple(sorted(k for k, s in shapes.items() if len(s) == 1))
    else:
        low = model.low_dim_keys
    if model.image_keys is None:
        images = tuple(sorted(k for k, s in shapes.items() if len(s) == 3 and s[2] == 3))
    else:
        images = model.image_keys
    for key in (*low, *images):
        if key not in shapes:
            raise ConfigError(f"observation key {key!r} not recorded; recorded: {', '.join(sorted(shapes))}")
    for key in low:
        if len(shapes[key]) != 1:
            raise ConfigError(f"low-dim key {key!r} has shape {shapes[key]}, expected 1-D")
    for key in images:
        if len(shapes[key]) != 3 or shapes[key][2] != 3:
            raise ConfigError(f"image key {key!r} has shape {shapes[key]}, expected (H, W, 3)")
    if not low and not images:
        raise ConfigError("no observation keys selected")
    _check_crop(model.crop_hw, {k: shapes[k] for k in images})
    return ObservationLayout(
        low,
        tuple(shapes[k][0] for k in low),
        images,
        tuple((shapes[k][0], shapes[k][1], shapes[k][2]) for k in images),
    )


def _check_crop(crop_hw: tuple[int, int] | None, images: dict[str, tuple[int, ...]]) -> None:
    """A crop larger than an image would silently be no crop at all: refuse it."""
    if crop_hw is None:
        return
    for key, shape in images.items():
        if shape[0] < crop_hw[0] or shape[1] < crop_hw[1]:
            raise ConfigError(
                f"crop {crop_hw[0]}x{crop_hw[1]} is larger than {key!r} ({shape[0]}x{shape[1]}); record "
                "larger images (the paper presets crop 128x128 ones) or set --model.crop-hw"
            )


def load_episodes(data_dirs: Iterable[Path]) -> list[Episode]:
    """Every training episode (demos and collection episodes) under ``data_dirs``, in order."""
    episodes: list[Episode] = []
    for directory in data_dirs:
        if not Path(directory).is_dir():
            raise DatasetError(f"episode directory {directory} does not exist")
        for episode in iter_episodes(Path(directory)):
            if episode.header.source is EpisodeSource.EVALUATION or episode.n_ticks == 0:
                continue
            episodes.append(episode)
    if not episodes:
        raise DatasetError(f"no demo or collection episodes with ticks under {list(data_dirs)}")
    return episodes


def _check_headers(headers: Sequence[EpisodeHeader], layout: ObservationLayout, action_dim: int) -> None:
    for header in headers:
        if header.action_dim != action_dim:
            raise DatasetError(f"episode {header.episode_id}: action_dim {header.action_dim} != {action_dim}")
        for key, shape in layout.shapes.items():
            if tuple(header.observation_shapes.get(key, ())) != shape:
                raise DatasetError(f"episode {header.episode_id}: observation {key!r} is not {shape}")


class EpisodeDataset:
    """All anchors of a set of episodes, with flat observation and action arrays."""

    def __init__(self, episodes: Sequence[Episode], model: ModelConfig) -> None:
        if not episodes:
            raise DatasetError("no episodes")
        self.model = model
        self.layout = resolve_layout(dict(episodes[0].header.observation_shapes), model)
        _check_headers([e.header for e in episodes], self.layout, model.action_dim)
        low_parts: list[Array] = []
        image_parts: dict[str, list[Array]] = {k: [] for k in self.layout.image_keys}
        actions: list[Array] = []
        kinds: list[Array] = []
        anchors: list[Array] = []
        obs_idx: list[Array] = []
        act_idx: list[Array] = []
        episode_of: list[Array] = []
        offset = 0
        t_o, t_p = model.obs_history, model.horizon
        for number, episode in enumerate(episodes):
            n = episode.n_ticks
            if self.layout.low_dim_keys:
                low_parts.append(
                    np.concatenate([episode.observation[k] for k in self.layout.low_dim_keys], axis=1)
                )
            for key in self.layout.image_keys:
                image_parts[key].append(np.asarray(episode.observation[key], dtype=np.uint8))
            actions.append(episode.columns["training_target"])
            if episode.header.source is EpisodeSource.DEMO:
                kind = np.full(n, AnchorKind.DEMO, dtype=np.int8)
            else:
                kind = np.where(episode.any_intervening, AnchorKind.INTERVENTION, AnchorKind.AUTONOMOUS)
            ticks = np.flatnonzero(~episode.columns["holding"].astype(bool))
            kinds.append(kind[ticks].astype(np.int8))
            obs_idx.append(offset + np.clip(ticks[:, None] + np.arange(-t_o + 1, 1), 0, n - 1))
            act_idx.append(offset + np.clip(ticks[:, None] + np.arange(t_p), 0, n - 1))
            episode_of.append(np.full(len(ticks), number, dtype=np.int64))
            anchors.append(offset + ticks)
            offset += n
        self.n_ticks = offset
        self.low_dim: Array = (
            np.concatenate(low_parts).astype(np.float32) if low_parts else np.zeros((offset, 0), np.float32)
        )  # (N_ticks, D)
        self.images: dict[str, Array] = {k: np.concatenate(v) for k, v in image_parts.items()}
        self.actions: Array = np.concatenate(actions).astype(np.float32)  # (N_ticks, A)
        self.kinds: Array = np.concatenate(kinds)  # (N,)
        self.obs_index: Array = np.concatenate(obs_idx)  # (N, T_o) flat tick indices
        self.action_index: Array = np.concatenate(act_idx)  # (N, T_p)
        self.anchor_tick: Array = np.concatenate(anchors)  # (N,) flat tick of the newest obs
        self.episode_of: Array = np.concatenate(episode_of)  # (N,)
        if len(self.kinds) == 0:
            raise DatasetError("every tick of every episode was a holding tick")

    @classmethod
    def from_dirs(cls, data_dirs: Iterable[Path], model: ModelConfig) -> EpisodeDataset:
        return cls(load_episodes(data_dirs), model)

    def __len__(self) -> int:
        return len(self.kinds)

    def batch(self, indices: Array) -> dict[str, Array]:
        """Gather anchors: ``low_dim`` (B, T_o, D), ``image/<key>`` (B, T_o, H, W, 3), ``actions``."""
        obs = self.obs_index[indices]
        out = {"low_dim": self.low_dim[obs], "actions": self.actions[self.action_index[indices]]}
        for key, images in self.images.items():
            out[f"image/{key}"] = images[obs]
        return out

    def anchor_observations(self, indices: Array) -> dict[str, Array]:
        """The newest observation of each anchor: ``low_dim`` (B, D), ``image/<key>`` (B, H, W, 3)."""
        ticks = self.anchor_tick[indices]
        out = {"low_dim": self.low_dim[ticks]}
        for key, images in self.images.items():
            out[f"image/{key}"] = images[ticks]
        return out

    def pools(self, dr_setting: str) -> tuple[Array, Array]:
        """(D_I, D_R) anchor indices; D_R holds demos, plus autonomous ticks in the sim setting."""
        if dr_setting not in DR_SETTINGS:
            raise ConfigError(f"dr_setting {dr_setting!r}; valid: {', '.join(DR_SETTINGS)}")
        d_i = np.flatnonzero(self.kinds == AnchorKind.INTERVENTION)
        in_r = self.kinds == AnchorKind.DEMO
        if dr_setting == "sim":
            in_r |= self.kinds == AnchorKind.AUTONOMOUS
        return d_i, np.flatnonzero(in_r)


class BatchSampler:
    """Anchor indices per step. IWR: half from D_I, half from D_R, each drawn uniformly.

    Deterministic: step ``s`` on rank ``r`` uses the generator seeded with (seed, r, s), so a
    resumed run draws exactly the batches the uninterrupted run would have drawn.
    """

    def __init__(
        self, dataset: EpisodeDataset, batch_size: int, seed: int, iwr: bool, dr_setting: str, rank: int = 0
    ) -> None:
        self.batch_size = batch_size
        self.seed = seed
        self.rank = rank
        d_i, d_r = dataset.pools(dr_setting)
        self.iwr = iwr and len(d_i) > 0 and len(d_r) > 0
        if iwr and not self.iwr:
            log.warning(
                "IWR requested but D_I has %d and D_R %d anchors: sampling uniformly from what exists",
                len(d_i),
                len(d_r),
            )
        self.d_i, self.d_r = d_i, d_r
        self.all = np.concatenate([d_i, d_r]) if iwr else np.arange(len(dataset))
        if len(self.all) == 0:
            raise DatasetError(f"no anchors to sample (dr_setting={dr_setting})")

    def indices(self, step: int) -> Array:
        rng = np.random.default_rng((self.seed, self.rank, step))
        if not self.iwr:
            return rng.choice(self.all, size=self.batch_size)
        half = self.batch_size // 2
        return np.concatenate(
            [rng.choice(self.d_i, size=half), rng.choice(self.d_r, size=self.batch_size - half)]
        )
