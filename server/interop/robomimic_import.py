"""Import a robomimic HDF5 dataset as base demonstrations: one ``.episode`` file (source demo) per demo.

Each ``data/demo_<i>`` becomes an episode that ``blendagger train --data-dirs DIR`` trains on:
``actions`` (T, 7) become the training target (and the executed, policy and blended actions: the
demonstrator drove alone, alpha = 1, no intervention), the observations are read under the
project's keys (robomimic's ``object`` is the adapter's ``object-state``, the ``robot0_*`` keys
are the same), ``states`` (when there) become the ``sim_state`` column and the demo's
``model_file`` the header's MJCF, ``env_args`` the header's ``SIM_ENV``. robomimic's actions
for robosuite's OSC_POSE delta controller are the project's normalised command (the MuJoCo
adapter passes it to the same controller, ``server.interop.robomimic_hdf5``); a file with other
actions (joint velocities, absolute poses) still imports, but a policy trained on it commands
something else: :attr:`ImportConfig.action_dim` is checked, the meaning is not.

Which observations: the MuJoCo adapter's low-dim keys by default (what its stations report), or
``obs_keys``; an ``(H, W, 3)`` uint8 key (``agentview_image``) becomes a camera key (stored as
JPEG, as the recorder stores camera frames). Files that lack a key, a ``data`` group or
``actions``, have rows that disagree, or are not HDF5 get one clear :class:`RobomimicImportError`.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import h5py
import numpy as np
import numpy.typing as npt

from robot_adapters.mujoco_sim import LOW_DIM_KEYS
from robot_adapters.tasks import ENV_NAME_TO_TASK
from server.core.arbitration import DofGroups
from server.core.episode_format import (
    EPISODE_SUFFIX,
    EpisodeFooter,
    EpisodeFormatError,
    EpisodeHeader,
    EpisodeSource,
    TickRecord,
)
from server.core.episode_metadata import IMPORTED_FROM, SIM_ENV
from server.core.episode_writer import EpisodeWriter
from server.interop.robomimic_hdf5 import ROBOSUITE_ENV_TYPE, robomimic_obs_key

Array = npt.NDArray[Any]
ACTION_DIM: Final = 7
FLUSH_TICKS: Final = 256


class RobomimicImportError(ValueError):
    """A file that is not a robomimic dataset this project can train on."""


@dataclass(frozen=True)
class ImportConfig:
    """What to read from a robomimic file."""

    obs_keys: tuple[str, ...] = LOW_DIM_KEYS
    """Project observation keys to import (robomimic's "object" is "object-state")."""
    task: str | None = None
    """Task of the episodes (None: from env_args' env_name, e.g. Lift -> lift)."""
    control_rate_hz: float | None = None
    """Control rate of the demos [Hz] (None: env_args' env_kwargs.control_freq)."""
    filter_key: str | None = None
    """Import only the demos of this mask (e.g. "train"); None: every demo."""
    action_dim: int = ACTION_DIM
    """The actions' width the project's policies command."""

    def __post_init__(self) -> None:
        if not self.obs_keys:
            raise ValueError("obs_keys must not be empty")
        if self.control_rate_hz is not None and not self.control_rate_hz > 0:
            raise ValueError(f"control_rate_hz must be positive, got {self.control_rate_hz}")


def import_robomimic(path: Path, out_dir: Path, config: ImportConfig | None = None) -> list[Path]:
    """Write one episode per demo of ``path`` into ``out_dir``; return their paths (demo order)."""
    config = config or ImportConfig()
    path = Path(path)
    if not path.is_file():
        raise RobomimicImportError(f"{path}: no such file")
    if not h5py.is_hdf5(path):
        raise RobomimicImportError(f"{path} is not an HDF5 file")
    with h5py.File(path, "r") as file:
        data = file.get("data")
        if not isinstance(data, h5py.Group):
            raise RobomimicImportError(f"{path} has no 'data' group: not a robomimic dataset")
        names = _demo_names(file, data, config.filter_key, path)
        env_args = _env_args(data, path)
        task, rate = _task_and_rate(env_args, config, path)
        stem = re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem)[:60].lstrip(".-") or "robomimic"
        targets = [Path(out_dir) / f"{stem}_{name}{EPISODE_SUFFIX}" for name in names]
        if existing := [t.name for t in targets if t.exists()]:
            held = ", ".join(existing[:3])
            raise RobomimicImportError(f"{out_dir} already holds {held}: choose another --out")
        demos = [_read_demo(data[name], name, config, path) for name in names]  # checked before writing
        written = []
        for name, demo, target in zip(names, demos, targets, strict=True):
            written.append(_write(target, demo, f"robomimic:{path.name}#{name}", task, rate, env_args))
    return written


@dataclass(frozen=True)
class _Demo:
    actions: Array  # (T, A)
    observation: dict[str, Array]  # project key -> (T, *shape)
    camera_keys: tuple[str, ...]
    states: Array | None  # (T, D)
    model_xml: str
    success: bool | None


def _demo_names(file: h5py.File, data: h5py.Group, filter_key: str | None, path: Path) -> list[str]:
    if filter_key is None:
        names = [name for name in data if isinstance(data[name], h5py.Group)]
    else:
        masks = file.get("mask")
        if not isinstance(masks, h5py.Group) or filter_key not in masks:
            valid = ", ".join(sorted(masks)) if isinstance(masks, h5py.Group) else "none"
            raise RobomimicImportError(f"{path}: no mask {filter_key!r}; masks: {valid}")
        names = [n.decode() if isinstance(n, bytes) else str(n) for n in masks[filter_key][()]]
        missing = [n for n in names if n not in data]
        if missing:
            raise RobomimicImportError(f"{path}: mask {filter_key!r} names missing demos {missing[:3]}")
    if not names:
        raise RobomimicImportError(f"{path}: no demos under 'data'")
    return sorted(names, key=_demo_order)


def _demo_order(name: str) -> tuple[int, str]:
    """demo_2 before demo_10 (robomimic sorts by the number too)."""
    number = name[5:]
    return (int(number) if name.startswith("demo_") and number.isdigit() else 1 << 62, name)


def _env_args(data: h5py.Group, path: Path) -> dict[str, Any]:
    raw = data.attrs.get("env_args")
    if raw is None:
        return {}
    try:
        args = json.loads(raw)
    except (TypeError, ValueError) as exc:
        raise RobomimicImportError(f"{path}: data.attrs['env_args'] is not JSON: {exc}") from exc
    if not isinstance(args, dict):
        raise RobomimicImportError(f"{path}: data.attrs['env_args'] is not a JSON object")
    return args


def _task_and_rate(env_args: Mapping[str, Any], config: ImportConfig, path: Path) -> tuple[str, float]:
    env_name = env_args.get("env_name")
    task = config.task
    if task is None:
        if not isinstance(env_name, str) or not env_name:
            raise RobomimicImportError(f"{path}: no env_args.env_name to name the task: pass --task")
        task = ENV_NAME_TO_TASK.get(env_name, env_name)
    rate = config.control_rate_hz
    if rate is None:
        kwargs = env_args.get("env_kwargs")
        freq = kwargs.get("control_freq") if isinstance(kwargs, dict) else None
        if isinstance(freq, bool) or not isinstance(freq, int | float) or not freq > 0:
            raise RobomimicImportError(f"{path}: no env_args.env_kwargs.control_freq: pass --control-rate-hz")
        rate = float(freq)
    return task, rate


def _read_demo(group: Any, name: str, config: ImportConfig, path: Path) -> _Demo:
    where = f"{path.name}: {name}"
    if not isinstance(group, h5py.Group):
        raise RobomimicImportError(f"{where} is not a group")
    if "actions" not in group:
        raise RobomimicImportError(f"{where} has no 'actions'")
    actions = np.asarray(group["actions"][()], dtype=np.float64)
    if actions.ndim != 2 or actions.shape[1] != config.action_dim or len(actions) == 0:
        raise RobomimicImportError(
            f"{where}: actions must be (T >= 1, {config.action_dim}), got {actions.shape}"
        )
    if not np.isfinite(actions).all():
        raise RobomimicImportError(f"{where}: actions are not all finite")
    n = len(actions)
    observation, cameras = _read_observations(group, n, config.obs_keys, where)
    states = None
    if "states" in group:
        states = np.asarray(group["states"][()], dtype=np.float64)
        if states.ndim != 2 or len(states) != n or not np.isfinite(states).all():
            raise RobomimicImportError(f"{where}: states must be finite (T={n}, D), got {states.shape}")
    model = group.attrs.get("model_file", "")
    model_xml = model.decode() if isinstance(model, bytes) else str(model)
    success = None
    if "rewards" in group:
        rewards = np.asarray(group["rewards"][()], dtype=np.float64).reshape(-1)
        success = bool(len(rewards) and rewards.max() > 0)
    return _Demo(actions, observation, tuple(cameras), states, model_xml, success)


def _read_observations(
    group: h5py.Group, n: int, keys: tuple[str, ...], where: str
) -> tuple[dict[str, Array], list[str]]:
    """The observations under the project's ``keys``, and which of them are camera frames."""
    obs = group.get("obs")
    if not isinstance(obs, h5py.Group):
        raise RobomimicImportError(f"{where} has no 'obs' group")
    observation: dict[str, Array] = {}
    cameras: list[str] = []
    for key in keys:
        stored = next((k for k in (robomimic_obs_key(key), key) if k in obs), None)
        if stored is None:
            raise RobomimicImportError(
                f"{where}: no observation {robomimic_obs_key(key)!r} (project key {key!r}); the file has "
                f"{', '.join(sorted(obs))}; choose others with --obs-keys"
            )
        values = np.asarray(obs[stored][()])
        image = values.ndim == 4 and values.shape[-1] == 3 and values.dtype == np.uint8
        if values.shape[:1] != (n,) or not (values.ndim == 2 or image):
            raise RobomimicImportError(
                f"{where}: obs/{stored} must be (T={n}, D) or (T={n}, H, W, 3) uint8, got "
                f"{values.dtype} {values.shape}"
            )
        if image:
            cameras.append(key)
        elif not np.isfinite(values).all():
            raise RobomimicImportError(f"{where}: obs/{stored} is not all finite")
        observation[key] = values if image else values.astype(np.float64)
    return observation, cameras


def _write(
    target: Path, demo: _Demo, origin: str, task: str, rate: float, env_args: Mapping[str, Any]
) -> Path:
    groups = DofGroups()
    metadata: dict[str, Any] = {IMPORTED_FROM: origin}
    if env_args.get("type") == ROBOSUITE_ENV_TYPE:
        metadata[SIM_ENV] = {
            "env_name": str(env_args.get("env_name", "")),
            "env_version": str(env_args.get("env_version", "")),
            "env_kwargs": dict(env_args.get("env_kwargs") or {}),
        }
    states = demo.states
    now = time.time()
    header = EpisodeHeader(
        episode_id=target.stem,
        source=EpisodeSource.DEMO,
        task=task,
        mode="autonomous",
        action_dim=demo.actions.shape[1],
        group_names=groups.names,
        observation_shapes={k: tuple(v.shape[1:]) for k, v in demo.observation.items()},
        control_rate_hz=rate,
        created_unix_s=now,
        metadata=metadata,
        camera_keys=demo.camera_keys,
        sim_state_dim=0 if states is None else int(states.shape[1]),
        sim_model_xml=demo.model_xml if states is not None else "",
    )
    try:
        writer = EpisodeWriter(target, header)
    except EpisodeFormatError as exc:
        raise RobomimicImportError(f"{origin}: {exc}") from exc
    n_groups = groups.count
    for t, action in enumerate(demo.actions):
        writer.append(
            TickRecord(
                tick=t,
                t_monotonic_s=t / rate,
                t_wall_s=now + t / rate,
                observation={k: v[t] for k, v in demo.observation.items()},
                human_action=np.zeros_like(action),
                human_present=False,
                policy_action=action,
                policy_available=True,
                blended_action=action,
                executed_action=action,
                training_target=action,
                similarity=np.ones(n_groups),
                magnitude=np.zeros(n_groups),
                alpha_target=np.ones(n_groups),
                alpha=np.ones(n_groups),
                intervening=np.zeros(n_groups, dtype=bool),
                confidence=1.0,
                sim_state=None if states is None else states[t],
            )
        )
        if writer.n_pending >= FLUSH_TICKS:
            writer.flush()
    reason = "success" if demo.success else "imported"
    writer.close(EpisodeFooter(len(demo.actions), time.time(), reason, demo.success))
    return target
