"""Export episodes to a robomimic-style HDF5 file.

Layout (robomimic's, plus our per-tick extras)::

    data                      attrs: total (ticks), env_args (JSON), n_demos, + caller's attrs
    data/demo_<i>             attrs: num_samples, episode_id, source, mode, seed, status,
                                     success, highest_subtask, interrupted, control_rate_hz,
                                     group_names, header_metadata (JSON)
    data/demo_<i>/obs/<key>        (T, *shape)  observation per tick; camera frames decoded:
                                   obs/<name>_image (T, H, W, 3) uint8 RGB, as robomimic's
    data/demo_<i>/camera_frame_index/<key>  (T,) int64  each camera frame's index on its camera
    data/demo_<i>/camera_frame_age_s/<key>  (T,) float  its age when the loop used it [s]
    data/demo_<i>/next_obs/<key>   (T, *shape)  observation of the next tick (last one repeated)
    data/demo_<i>/actions          (T, A)       the recorded training target
    data/demo_<i>/dones            (T,)  int64  1 on the last tick
    data/demo_<i>/rewards          (T,)  float  sparse: 1 on the last tick of a successful episode
    data/demo_<i>/<column>         every column of ``server.core.episode_format`` under its own name
                                   (alpha (T, G), intervening (T, G), human_action (T, A),
                                   policy_action, blended_action, executed_action, ...)
    mask/<filter>             robomimic filter keys: demo names by source and "successful"

Only episodes worth training on are exported: complete or interrupted (data up to the last
flush), never discarded or still running, with at least one tick, and (unless asked) no
evaluation rollouts. The file is written to a
temporary name and renamed, so a reader never sees half a file.
"""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from server.core.episode_format import COLUMN_NAMES, Episode, EpisodeSource
from server.core.episode_reader import read_episode
from server.lab.db import Conflict, EpisodeRow, EpisodeStatus

EXPORTED_STATUSES = (
    EpisodeStatus.COMPLETE,
    EpisodeStatus.INTERRUPTED,
    EpisodeStatus.FAILED,
)  # all kept ticks


class ExportError(Conflict):
    """Nothing to export, or an episode file that cannot be read."""


@dataclass(frozen=True)
class EpisodeLabels:
    """Labels kept in the database (they override the footer's, which may be absent)."""

    success: bool | None = None
    highest_subtask: int | None = None
    status: str = ""
    round_id: int | None = None


def export_episode_rows(
    rows: Iterable[EpisodeRow], out_path: Path, attrs: dict[str, Any], *, include_evaluation: bool = False
) -> int:
    """Export the exportable episodes among ``rows``; return how many were written.

    Evaluation rollouts are left out unless ``include_evaluation`` (they are not training data).
    """
    selected: list[tuple[Episode, EpisodeLabels]] = []
    for row in rows:
        if row.status not in EXPORTED_STATUSES or row.path is None:
            continue
        if row.source == EpisodeSource.EVALUATION.value and not include_evaluation:
            continue
        path = Path(row.path)
        if not path.is_file():
            raise ExportError(f"episode {row.id}: file {path} is missing")
        episode = read_episode(path)
        if episode.n_ticks == 0:
            continue
        labels = EpisodeLabels(row.success, row.highest_subtask, row.status.value, row.round_id)
        selected.append((episode, labels))
    if not selected:
        raise ExportError("no complete or interrupted episodes with ticks to export")
    export_episodes(selected, out_path, attrs)
    return len(selected)


def export_episodes(
    episodes: Sequence[tuple[Episode, EpisodeLabels]], out_path: Path, attrs: dict[str, Any]
) -> None:
    """Write ``episodes`` (in order, as demo_0, demo_1, ...) to ``out_path``."""
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp_path = out_path.with_name(f".{out_path.name}.tmp-{uuid.uuid4().hex}")
    masks: dict[str, list[str]] = {}
    total = 0
    try:
        with h5py.File(tmp_path, "w") as file:
            data = file.create_group("data")
            for index, (episode, labels) in enumerate(episodes):
                name = f"demo_{index}"
                success = _write_demo(data.create_group(name), episode, labels)
                total += episode.n_ticks
                masks.setdefault(f"source_{episode.header.source.value}", []).append(name)
                if success:
                    masks.setdefault("successful", []).append(name)
            first = episodes[0][0].header
            data.attrs["total"] = total
            data.attrs["n_demos"] = len(episodes)
            data.attrs["env_args"] = json.dumps(
                {
                    "env_name": first.task,
                    "type": "blendagger",
                    "env_kwargs": {},
                    "control_rate_hz": first.control_rate_hz,
                }
            )
            for key, value in attrs.items():
                data.attrs[key] = value if isinstance(value, (int, float, str, bool)) else json.dumps(value)
            mask = file.create_group("mask")
            for key, names in sorted(masks.items()):
                mask.create_dataset(key, data=np.array(names, dtype="S"))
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
    group.attrs["header_metadata"] = json.dumps(header.metadata, default=str)
    group.attrs["camera_keys"] = json.dumps(list(header.camera_keys))
    obs, next_obs = group.create_group("obs"), group.create_group("next_obs")
    for key, values in episode.observation.items():  # (T, *shape)
        obs.create_dataset(key, data=values)
        next_obs.create_dataset(key, data=np.concatenate([values[1:], values[-1:]]))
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
    for column in COLUMN_NAMES:
        group.create_dataset(column, data=episode.columns[column])
    return success
