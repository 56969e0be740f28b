"""A LeRobot dataset -> a folder of .episode files, base demonstrations for ``blendagger train``.

Read through LeRobot's own reader (``LeRobotDataset(repo_id, root=...)``, frame by frame, so images
and videos are decoded as LeRobot decodes them). Each LeRobot episode becomes one episode of source
``demo``: ``action`` is its ``training_target`` (and, unless the dataset carries the
``blendagger.*`` fields of an export, also its policy, blended and executed action, with alpha 1,
no intervention and C = 1, as scripted demonstrations are recorded: ``robot_adapters.demos``);
each 1-D ``observation.*`` feature (``observation.state``, ``observation.environment_state``, ...) is
split back into the observation keys its dimension names give (``key[i]``, as ``lerobot_export``
names them) or kept as one key, its name after the prefix (``state``); ``observation.images.<camera>``
become ``<camera>_image`` camera frames (JPEG, episode format 2). The task string is LeRobot's;
provenance (round, method, participant, the original source and episode id) goes in the header
metadata under ``server.core.episode_metadata``'s keys when the dataset has it.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server.core.arbitration import DofGroups
from server.core.episode_format import EPISODE_SUFFIX, EpisodeFooter, EpisodeHeader, EpisodeSource, TickRecord
from server.core.episode_metadata import METHOD, PARTICIPANT, ROUND
from server.core.episode_writer import EpisodeWriter
from server.interop import lerobot_features as lf

log = logging.getLogger(__name__)
Array = npt.NDArray[Any]


class LeRobotImportError(ValueError):
    """The dataset cannot be imported as asked (the message says why)."""


@dataclass(frozen=True)
class LeRobotImportConfig:
    dataset_root: Path
    """The LeRobot dataset's root folder (meta/info.json inside)."""
    output_dir: Path
    """Folder for the .episode files (created; existing episode files are never overwritten)."""
    repo_id: str = "blendagger/import"
    """Repo id given to LeRobot (a name only: nothing is downloaded)."""
    task: str | None = None
    """Task name for the episodes; None: each LeRobot episode's own task string."""
    prefix: str = "lerobot"
    """Episode ids are <prefix>-<episode index>."""


@dataclass(frozen=True)
class LeRobotImportSummary:
    paths: tuple[Path, ...]
    n_frames: int


def _numpy(value: Any) -> Array:
    return np.asarray(value.numpy() if hasattr(value, "numpy") else value)


@dataclass(frozen=True)
class _Mapping:
    """Which LeRobot feature becomes which observation key(s)."""

    vectors: dict[str, tuple[tuple[str, int], ...]]  # 1-D observation.* feature -> (key, size), in order
    cameras: dict[str, str]  # observation.images.* feature -> <camera>_image
    shapes: dict[str, tuple[int, ...]]
    groups: tuple[str, ...]
    has_blendagger: bool

    @classmethod
    def of(cls, features: dict[str, dict[str, Any]]) -> _Mapping:
        shapes: dict[str, tuple[int, ...]] = {}
        vectors: dict[str, tuple[tuple[str, int], ...]] = {}
        cameras: dict[str, str] = {}
        for name, spec in features.items():
            shape = tuple(int(n) for n in spec["shape"])
            if name.startswith(lf.IMAGES_PREFIX):
                if spec["dtype"] not in ("image", "video") or len(shape) != 3:
                    raise LeRobotImportError(f"camera feature {name!r} is {spec['dtype']} {shape}")
                h, w, c = shape if shape[2] == 3 else (shape[1], shape[2], shape[0])
                cameras[name] = lf.camera_key(name)
                shapes[cameras[name]] = (h, w, c)
            elif name.startswith("observation.") and len(shape) == 1:
                parts = lf.split_state_names(spec.get("names"))
                whole = ((name.removeprefix("observation."), shape[0]),)
                vectors[name] = tuple(parts) if parts and sum(n for _, n in parts) == shape[0] else whole
                shapes.update({key: (size,) for key, size in vectors[name]})
        if len(shapes) != sum(len(v) for v in vectors.values()) + len(cameras):
            raise LeRobotImportError(f"observation features {sorted(features)} map to clashing keys")
        if not shapes:
            raise LeRobotImportError("the dataset has no observation.* features")
        alpha = features.get(lf.feature("alpha"))
        names = alpha.get("names") if alpha else None
        groups = tuple(str(n) for n in names) if isinstance(names, list) else DofGroups().names
        has = all(lf.feature(n) in features for n in (*lf.ACTION_FIELDS, *lf.GROUP_FIELDS, "confidence"))
        return cls(vectors, cameras, shapes, groups, has)

    def observation(self, frame: dict[str, Any]) -> dict[str, Array]:
        obs: dict[str, Array] = {}
        for name, parts in self.vectors.items():
            vector = _numpy(frame[name]).astype(np.float64)
            start = 0
            for key, size in parts:
                obs[key] = vector[start : start + size]
                start += size
        for name, key in self.cameras.items():
            image = _numpy(frame[name])  # (3, H, W) float in [0, 1], as LeRobot returns images
            if image.shape[0] == 3 and image.ndim == 3:
                image = image.transpose(1, 2, 0)
            obs[key] = np.clip(np.rint(image.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
        return obs


def _tick(frame: dict[str, Any], mapping: _Mapping, t: int, fps: int) -> TickRecord:
    action = _numpy(frame[lf.ACTION]).astype(np.float64)
    g = len(mapping.groups)

    def field(name: str, default: Array) -> Array:
        if not mapping.has_blendagger:
            return default
        return np.atleast_1d(_numpy(frame[lf.feature(name)]))

    flags = {name: bool(field(name, np.array([name == "policy_available"]))[0]) for name in lf.FLAG_FIELDS}
    time_key = lf.feature(lf.TIME_FIELD)
    time_s = float(np.atleast_1d(_numpy(frame[time_key]))[0]) if time_key in frame else t / fps
    return TickRecord(
        tick=t,
        t_monotonic_s=time_s,
        t_wall_s=time_s,
        observation=mapping.observation(frame),
        human_action=field("human_action", np.zeros_like(action)).astype(np.float64),
        human_present=flags["human_present"],
        policy_action=field("policy_action", action).astype(np.float64),
        policy_available=flags["policy_available"],
        blended_action=field("blended_action", action).astype(np.float64),
        executed_action=field("executed_action", action).astype(np.float64),
        training_target=action,
        similarity=field("similarity", np.ones(g)).astype(np.float64),
        magnitude=field("magnitude", np.zeros(g)).astype(np.float64),
        alpha_target=field("alpha_target", np.ones(g)).astype(np.float64),
        alpha=field("alpha", np.ones(g)).astype(np.float64),
        intervening=field("intervening", np.zeros(g, bool)).astype(bool),
        confidence=float(field("confidence", np.array([1.0]))[0]),
        holding=flags["holding"],
        image_frame_index=dict.fromkeys(mapping.cameras.values(), t),
        image_age_s=dict.fromkeys(mapping.cameras.values(), 0.0),
    )


def _provenance(row: dict[str, Any]) -> dict[str, Any]:
    """Header metadata from an exported episode's columns (empty for other datasets)."""
    meta: dict[str, Any] = {}
    if isinstance(row.get(lf.EPISODE_METADATA_JSON), str):
        original = json.loads(row[lf.EPISODE_METADATA_JSON]).get("metadata") or {}
        meta.update({k: v for k, v in original.items() if isinstance(v, str | int | float | bool)})
    if isinstance(row.get(lf.EPISODE_ROUND), int) and row[lf.EPISODE_ROUND] != lf.NO_ROUND:
        meta[ROUND] = int(row[lf.EPISODE_ROUND])
    for key, column in ((METHOD, lf.EPISODE_METHOD), (PARTICIPANT, lf.EPISODE_PARTICIPANT)):
        if row.get(column):
            meta[key] = str(row[column])
    for name in ("source", "episode_id", "mode"):
        value = row.get(f"{lf.EPISODE_PREFIX}{name}")
        if value:
            meta[f"lerobot_original_{name}"] = str(value)
    return meta


def import_lerobot_dataset(config: LeRobotImportConfig) -> LeRobotImportSummary:
    """Write one demo episode per LeRobot episode into ``config.output_dir``."""
    root = Path(config.dataset_root)
    if not (root / "meta" / "info.json").is_file():
        raise LeRobotImportError(f"{root} is not a LeRobot dataset root (no meta/info.json)")
    from policy_worker.lerobot_runtime import import_lerobot as load_lerobot

    load_lerobot()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    try:
        dataset = LeRobotDataset(config.repo_id, root=root)
    except Exception as exc:  # LeRobot raises many kinds for a damaged dataset
        raise LeRobotImportError(f"LeRobot cannot read {root}: {type(exc).__name__}: {exc}") from exc
    features = dataset.meta.features
    if lf.ACTION not in features or len(features[lf.ACTION]["shape"]) != 1:
        raise LeRobotImportError(f"{root}: the dataset has no 1-D 'action' feature")
    action_dim = int(features[lf.ACTION]["shape"][0])
    mapping = _Mapping.of(features)
    fps = int(dataset.meta.fps)
    out = Path(config.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    n_frames = 0
    for row in dataset.meta.episodes:
        index = int(row["episode_index"])
        path = out / f"{config.prefix}-{index:05d}{EPISODE_SUFFIX}"
        if path.exists():
            raise LeRobotImportError(f"{path} exists; import into an empty folder")
        start, stop = int(row["dataset_from_index"]), int(row["dataset_to_index"])
        try:
            frames = [dataset[i] for i in range(start, stop)]
        except Exception as exc:  # a video LeRobot cannot decode here, a damaged file, ...
            hint = " (video features need torchcodec and FFmpeg)" if dataset.meta.video_keys else ""
            raise LeRobotImportError(
                f"LeRobot cannot read episode {index} of {root}{hint}: {type(exc).__name__}: {exc}"
            ) from exc
        if not frames:
            continue
        task = config.task or str(frames[0]["task"])
        header = EpisodeHeader(
            episode_id=path.stem,
            source=EpisodeSource.DEMO,
            task=task,
            mode="autonomous",
            action_dim=action_dim,
            group_names=mapping.groups,
            observation_shapes=mapping.shapes,
            control_rate_hz=float(fps),
            created_unix_s=time.time(),
            metadata={**_provenance(dict(row)), "lerobot_episode_index": index, "imported_from": str(root)},
            camera_keys=tuple(mapping.cameras.values()),
        )
        writer = EpisodeWriter(path, header)
        for t, frame in enumerate(frames):
            writer.append(_tick(frame, mapping, t, fps))
        writer.close(EpisodeFooter(n_ticks=len(frames), ended_unix_s=time.time(), reason="stopped"))
        paths.append(path)
        n_frames += len(frames)
    if not paths:
        raise LeRobotImportError(f"{root}: the dataset has no frames")
    return LeRobotImportSummary(tuple(paths), n_frames)
