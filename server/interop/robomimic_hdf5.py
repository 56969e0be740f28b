"""Export episodes as a robomimic HDF5 dataset that robomimic itself reads.

Layout (robomimic's, https://robomimic.github.io/docs/datasets/overview.html, plus our extras)::

    data                      attrs: total (ticks), env_args (JSON, robomimic's env metadata),
                                     n_demos, task, control_rate_hz, obs_key_map, + caller's attrs
    data/demo_<i>             attrs: num_samples, model_file (the MJCF, simulator episodes),
                                     episode_id, source, mode, seed, status, success,
                                     highest_subtask, interrupted, control_rate_hz, group_names,
                                     round_id, header_metadata (JSON), camera_keys (JSON)
    data/demo_<i>/states           (T, D)  the simulator's flattened state per tick (simulator
                                           episodes): what ``env.reset_to({"states": s})`` takes
    data/demo_<i>/obs/<key>        (T, *shape)  observation per tick under robomimic's key
                                   (``object-state`` -> ``object``, as robomimic's EnvRobosuite
                                   names it); camera frames decoded, obs/<name>_image (T, H, W, 3)
    data/demo_<i>/next_obs/<key>   (T, *shape)  observation of the next tick (last one repeated)
    data/demo_<i>/actions          (T, 7)  the recorded training target: the normalised
                                           OSC-delta command, robosuite's action for the arm
    data/demo_<i>/dones            (T,)  int64  1 on the last tick
    data/demo_<i>/rewards          (T,)  float  sparse: 1 on the last tick of a successful episode
    data/demo_<i>/<column>         every other column of the episode under its own name (alpha,
                                   intervening, human_action, policy_action, ...)
    data/demo_<i>/camera_frame_index/<key>, camera_frame_age_s/<key>   (T,) per camera
    mask/train, mask/valid    robomimic's split (disjoint, together every demo)
    mask/<filter>             demo names by source ("source_demo", ...) and "successful"

``env_args`` is what robomimic's ``EnvUtils.create_env_from_metadata`` takes: ``type`` 1
(robomimic's ``EnvType.ROBOSUITE_TYPE``), the robosuite ``env_name`` ("Lift"), ``env_version`` and
the ``env_kwargs`` the MuJoCo adapter built its environment with (robots, controller_configs as
robosuite 1.5 wants them, control_freq, ...), recorded in the episode's header (``SIM_ENV``).
Episodes without a simulator (a real or fake robot, or recorded before simulator states) get
``type`` null: robomimic cannot build an environment for them, but trains on them.

A recorded observation is what the policy saw: robosuite samples its observables inside a
control step (at 30 Hz on its 2 ms physics step the sampling phase drifts), so the observation
replayed from ``states`` (robomimic's dataset_states_to_obs) can lag it by up to one tick of
motion (millimetres, hundredths of a radian). The state itself is exact.
"""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import h5py
import numpy as np

from server.core.episode_columns import SIM_STATE_COLUMN
from server.core.episode_format import COLUMN_NAMES, Episode, EpisodeHeader
from server.core.episode_metadata import SIM_ENV

ROBOSUITE_ENV_TYPE: Final = 1  # robomimic.envs.env_base.EnvType.ROBOSUITE_TYPE
# project observation key -> robomimic's name for it (EnvRobosuite.get_observation)
OBS_KEY_TO_ROBOMIMIC: Final[dict[str, str]] = {"object-state": "object"}


class RobomimicExportError(ValueError):
    """Episodes that cannot go into one robomimic file (none, or different environments)."""


@dataclass(frozen=True)
class EpisodeLabels:
    """Labels kept in the database (they override the footer's, which may be absent)."""

    success: bool | None = None
    highest_subtask: int | None = None
    status: str = ""
    round_id: int | None = None


@dataclass(frozen=True)
class SplitConfig:
    """robomimic's train/valid split (its split_train_val.py's rule, seeded)."""

    valid_ratio: float = 0.1
    """Fraction of demos in mask/valid (at least one when there are two or more demos)."""
    seed: int = 0
    """Seed of the shuffle that picks the validation demos."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.valid_ratio < 1.0:
            raise ValueError(f"valid_ratio must be in [0, 1), got {self.valid_ratio}")


def train_valid_split(names: Sequence[str], split: SplitConfig) -> tuple[list[str], list[str]]:
    """Disjoint (train, valid) lists covering ``names``, each in the order of ``names``."""
    n = len(names)
    n_valid = int(split.valid_ratio * n)
    if n >= 2 and split.valid_ratio > 0:
        n_valid = max(1, n_valid)
    chosen = set(np.random.default_rng(split.seed).permutation(n)[:n_valid].tolist())
    train = [name for i, name in enumerate(names) if i not in chosen]
    valid = [name for i, name in enumerate(names) if i in chosen]
    return train, valid


def env_args(headers: Sequence[EpisodeHeader]) -> dict[str, Any]:
    """robomimic's env metadata for episodes of one environment (``RobomimicExportError`` if mixed)."""
    envs = [h.metadata.get(SIM_ENV) for h in headers]
    first = envs[0]
    if not isinstance(first, dict) or any(not isinstance(e, dict) for e in envs):
        if any(isinstance(e, dict) for e in envs):
            raise RobomimicExportError("some episodes have a simulator environment and some do not")
        return {"env_name": headers[0].task, "type": None, "env_kwargs": {}}
    names = sorted({str(e["env_name"]) for e in envs if isinstance(e, dict)})
    if len(names) > 1:
        raise RobomimicExportError(f"episodes of different environments in one file: {', '.join(names)}")
    return {
        "env_name": str(first["env_name"]),
        "env_version": str(first.get("env_version", "")),
        "type": ROBOSUITE_ENV_TYPE,
        "env_kwargs": dict(first.get("env_kwargs", {})),
    }


def robomimic_obs_key(key: str) -> str:
    return OBS_KEY_TO_ROBOMIMIC.get(key, key)


def export_episodes(
    episodes: Sequence[tuple[Episode, EpisodeLabels]],
    out_path: Path,
    attrs: dict[str, Any],
    split: SplitConfig | None = None,
) -> None:
    """Write ``episodes`` (in order, as demo_0, demo_1, ...) to ``out_path``, atomically."""
    if not episodes:
        raise RobomimicExportError("no episodes to export")
    split = split or SplitConfig()
    args = env_args([episode.header for episode, _ in episodes])
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp_path = out_path.with_name(f".{out_path.name}.tmp-{uuid.uuid4().hex}")
    masks: dict[str, list[str]] = {}
    names: list[str] = []
    total = 0
    try:
        with h5py.File(tmp_path, "w") as file:
            data = file.create_group("data")
            for index, (episode, labels) in enumerate(episodes):
                name = f"demo_{index}"
                success = _write_demo(data.create_group(name), episode, labels)
                names.append(name)
                total += episode.n_ticks
                masks.setdefault(f"source_{episode.header.source.value}", []).append(name)
                if success:
                    masks.setdefault("successful", []).append(name)
            masks["train"], masks["valid"] = train_valid_split(names, split)
            first = episodes[0][0].header
            data.attrs["total"] = total
            data.attrs["n_demos"] = len(episodes)
            data.attrs["env_args"] = json.dumps(args)
            data.attrs["task"] = first.task
            data.attrs["control_rate_hz"] = first.control_rate_hz
            data.attrs["obs_key_map"] = json.dumps(OBS_KEY_TO_ROBOMIMIC)
            for key, value in attrs.items():
                data.attrs[key] = value if isinstance(value, (int, float, str, bool)) else json.dumps(value)
            mask = file.create_group("mask")
            for key, demo_names in sorted(masks.items()):
                mask.create_dataset(key, data=np.array(demo_names, dtype="S"))
        os.replace(tmp_path, out_path)
    finally:
        tmp_path.unlink(missing_ok=True)


def _write_demo(group: h5py.Group, episode: Episode, labels: EpisodeLabels) -> bool:
    header, n = episode.header, episode.n_ticks
    footer = episode.footer
    success = labels.success if labels.success is not None else bool(footer and footer.success)
    highest = labels.highest_subtask
    if highest is None and footer is not None and footer.highest_subtask is not None:
        highest = footer.highest_subtask
    group.attrs["num_samples"] = n
    if header.sim_model_xml:
        group.attrs["model_file"] = header.sim_model_xml
    group.attrs["episode_id"] = header.episode_id
    group.attrs["source"] = header.source.value
    group.attrs["mode"] = header.mode
    group.attrs["seed"] = -1 if header.seed is None else header.seed
    group.attrs["status"] = labels.status
    group.attrs["success"] = success
    group.attrs["highest_subtask"] = -1 if highest is None else highest
    group.attrs["interrupted"] = episode.interrupted
    group.attrs["control_rate_hz"] = header.control_rate_hz
    group.attrs["group_names"] = json.dumps(list(header.group_names))
    group.attrs["round_id"] = -1 if labels.round_id is None else labels.round_id
    metadata = {k: v for k, v in header.metadata.items() if k != SIM_ENV}  # env_args holds it
    group.attrs["header_metadata"] = json.dumps(metadata, default=str)
    group.attrs["camera_keys"] = json.dumps(list(header.camera_keys))
    if SIM_STATE_COLUMN in episode.columns:
        group.create_dataset("states", data=episode.columns[SIM_STATE_COLUMN])  # (T, D)
    obs, next_obs = group.create_group("obs"), group.create_group("next_obs")
    for key, values in episode.observation.items():  # (T, *shape)
        name = robomimic_obs_key(key)
        if name in obs:
            raise RobomimicExportError(
                f"episode {header.episode_id}: observations {key!r} and {name!r} collide"
            )
        obs.create_dataset(name, data=values)
        next_obs.create_dataset(name, data=np.concatenate([values[1:], values[-1:]]))
    for key in header.camera_keys:
        group.require_group("camera_frame_index").create_dataset(key, data=episode.image_frame_index[key])
        group.require_group("camera_frame_age_s").create_dataset(key, data=episode.image_age_s[key])
    group.create_dataset("actions", data=episode.columns["training_target"])  # (T, A)
    dones = np.zeros(n, dtype=np.int64)
    dones[-1] = 1
    rewards = np.zeros(n, dtype=np.float64)
    rewards[-1] = 1.0 if success else 0.0
    group.create_dataset("dones", data=dones)
    group.create_dataset("rewards", data=rewards)
    for column in (*COLUMN_NAMES, *(c for c in episode.columns if c not in COLUMN_NAMES)):
        if column != SIM_STATE_COLUMN:  # that one is "states"
            group.create_dataset(column, data=episode.columns[column])
    return success
