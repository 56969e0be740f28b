"""Episodes -> a LeRobot dataset, written by LeRobot's own writer (``LeRobotDataset.create``,
``add_frame``, ``save_episode``, ``finalize``; lerobot 0.4.4, dataset format v3.0).

Feature names: ``server.interop.lerobot_features``. Camera frames are written as LeRobot
writes them: ``image`` features (PNG inside the parquet files, lossless: the arrays read back are
the decoded JPEG frames of the episode exactly) or ``video`` features (LeRobot's encoder, lossy;
reading them back through LeRobot needs torchcodec and FFmpeg, which this environment lacks:
docs/interop.md). The dataset's fps is the episodes' control rate (all must agree) unless given.
Before anything is written every episode's header is checked, so bad input (no episodes, a torn
episode, mismatched shapes or rates, an existing output root) stops with one line and writes
nothing.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np

from server.core.episode_format import EPISODE_SUFFIX, Episode, EpisodeHeader, EpisodeSource
from server.core.episode_metadata import METHOD, PARTICIPANT, ROUND, read_int, read_str
from server.core.episode_reader import read_episode, read_header_footer
from server.interop import lerobot_features as lf

log = logging.getLogger(__name__)
ImageEncoding = Literal["image", "video"]
SOURCES: Final = tuple(source.value for source in EpisodeSource)


class LeRobotExportError(ValueError):
    """The episodes cannot be exported as asked (the message says why and what to do)."""


@dataclass(frozen=True)
class LeRobotExportConfig:
    """Which episodes become which LeRobot dataset."""

    episode_dirs: tuple[Path, ...]
    """Folders of .episode files (searched recursively)."""
    output_root: Path
    """The dataset's root folder; must not exist yet."""
    repo_id: str = "blendagger/episodes"
    """The dataset's LeRobot repo id (a name only: nothing is pushed)."""
    sources: tuple[str, ...] = SOURCES
    """Episode sources to export: demo, collection, evaluation."""
    fps: int | None = None
    """Frames per second; None: the episodes' control rate (which must be a whole number)."""
    image_encoding: ImageEncoding = "image"
    """Camera frames as LeRobot ``image`` features (PNG, lossless) or ``video`` features (AV1/H.264)."""
    vcodec: str = "libsvtav1"
    """LeRobot's video codec for ``video`` (libsvtav1, h264, hevc)."""
    allow_interrupted: bool = False
    """Export episodes that were cut by a crash (no footer, or a torn last record) as far as they go."""
    robot_type: str | None = None
    """LeRobot's robot_type field (informative)."""
    environment_state_keys: tuple[str, ...] = ()
    """1-D observation keys exported as ``observation.environment_state`` (LeRobot's object or scene
    state, which its diffusion policy needs when there is no camera) instead of in ``observation.state``."""

    def __post_init__(self) -> None:
        if not self.episode_dirs:
            raise LeRobotExportError("give at least one episode folder")
        bad = sorted(set(self.sources) - set(SOURCES))
        if bad or not self.sources:
            raise LeRobotExportError(f"sources {bad or '()'}: valid: {', '.join(SOURCES)}")
        if self.fps is not None and self.fps < 1:
            raise LeRobotExportError(f"fps must be a positive integer, got {self.fps}")
        if self.image_encoding not in ("image", "video"):
            raise LeRobotExportError(f"image_encoding {self.image_encoding!r}: valid: image, video")


@dataclass(frozen=True)
class LeRobotExportSummary:
    root: Path
    n_episodes: int
    n_frames: int
    fps: int
    skipped: tuple[str, ...]  # "<path>: why" for each episode left out


@dataclass(frozen=True)
class _Layout:
    """What every exported episode must share (from the first one)."""

    action_dim: int
    group_names: tuple[str, ...]
    state_keys: tuple[str, ...]
    state_sizes: tuple[int, ...]
    env_keys: tuple[str, ...]
    env_sizes: tuple[int, ...]
    camera_keys: tuple[str, ...]  # (H, W, 3) observation keys
    shapes: dict[str, tuple[int, ...]]

    @classmethod
    def of(cls, header: EpisodeHeader, where: Path, env_keys: tuple[str, ...] = ()) -> _Layout:
        shapes = {k: tuple(v) for k, v in header.observation_shapes.items()}
        for key in env_keys:
            if len(shapes.get(key, ())) != 1:
                raise LeRobotExportError(
                    f"{where}: environment_state key {key!r} is not a 1-D observation of the episode; "
                    f"1-D keys: {sorted(k for k, s in shapes.items() if len(s) == 1)}"
                )
        state = tuple(sorted(k for k, s in shapes.items() if len(s) == 1 and k not in env_keys))
        cameras = tuple(sorted(k for k, s in shapes.items() if len(s) == 3 and s[2] == 3))
        other = sorted(set(shapes) - set(state) - set(env_keys) - set(cameras))
        if other:
            raise LeRobotExportError(
                f"{where}: observation keys {other} are neither 1-D nor (H, W, 3) images; "
                "LeRobot has no feature for them"
            )
        cams = [lf.camera_feature(k) for k in cameras]
        if len(set(cams)) != len(cams):
            raise LeRobotExportError(f"{where}: camera keys {list(cameras)} map to the same LeRobot name")
        return cls(
            header.action_dim,
            tuple(header.group_names),
            state,
            tuple(shapes[k][0] for k in state),
            env_keys,
            tuple(shapes[k][0] for k in env_keys),
            cameras,
            shapes,
        )

    def features(self, image_encoding: ImageEncoding) -> dict[str, dict[str, Any]]:
        a, groups = self.action_dim, list(self.group_names)
        out: dict[str, dict[str, Any]] = {
            lf.ACTION: {"dtype": "float32", "shape": (a,), "names": lf.action_names(a)},
        }
        if self.state_keys:
            names = lf.state_names(self.state_keys, self.state_sizes)
            out[lf.STATE] = {"dtype": "float32", "shape": (len(names),), "names": names}
        if self.env_keys:
            names = lf.state_names(self.env_keys, self.env_sizes)
            out[lf.ENV_STATE] = {"dtype": "float32", "shape": (len(names),), "names": names}
        for key in self.camera_keys:
            out[lf.camera_feature(key)] = {
                "dtype": image_encoding,
                "shape": self.shapes[key],
                "names": ["height", "width", "channels"],
            }
        for name in lf.ACTION_FIELDS:
            out[lf.feature(name)] = {"dtype": "float32", "shape": (a,), "names": lf.action_names(a)}
        for name in lf.GROUP_FIELDS:
            dtype = "bool" if name == "intervening" else "float32"
            out[lf.feature(name)] = {"dtype": dtype, "shape": (len(groups),), "names": groups}
        for name in lf.FLAG_FIELDS:
            out[lf.feature(name)] = {"dtype": "bool", "shape": (1,), "names": None}
        for name in (*lf.SCALAR_FIELDS, lf.TIME_FIELD):
            out[lf.feature(name)] = {"dtype": "float32", "shape": (1,), "names": None}
        return out

    def check(self, header: EpisodeHeader, where: Path) -> None:
        other = _Layout.of(header, where, self.env_keys)
        for name in ("action_dim", "group_names", "shapes"):
            if getattr(other, name) != getattr(self, name):
                raise LeRobotExportError(
                    f"{where}: {name} {getattr(other, name)} differs from the first episode's "
                    f"{getattr(self, name)}; export episodes of one station and task layout together"
                )


def episode_paths(dirs: Sequence[Path]) -> list[Path]:
    paths: list[Path] = []
    for directory in dirs:
        if not Path(directory).is_dir():
            raise LeRobotExportError(f"episode folder {directory} does not exist")
        paths.extend(sorted(Path(directory).rglob(f"*{EPISODE_SUFFIX}")))
    if not paths:
        raise LeRobotExportError(f"no {EPISODE_SUFFIX} files under {', '.join(map(str, dirs))}")
    return paths


def _episode_columns(episode: Episode) -> dict[str, Any]:
    """The episode-level columns of LeRobot's episode table (``lerobot_features``)."""
    header, meta = episode.header, episode.header.metadata
    round_index = read_int(meta, ROUND)
    extra = {
        "seed": header.seed,
        "created_unix_s": header.created_unix_s,
        "control_rate_hz": header.control_rate_hz,
        "footer": None if episode.footer is None else dict(episode.footer.__dict__),
        "metadata": meta,
    }
    return {
        lf.EPISODE_ID: header.episode_id,
        lf.EPISODE_SOURCE: header.source.value,
        lf.EPISODE_MODE: header.mode,
        lf.EPISODE_ROUND: lf.NO_ROUND if round_index is None else round_index,
        lf.EPISODE_METHOD: read_str(meta, METHOD) or "",
        lf.EPISODE_PARTICIPANT: read_str(meta, PARTICIPANT) or "",
        lf.EPISODE_METADATA_JSON: json.dumps(extra, default=str, sort_keys=True),
    }


def _frames(episode: Episode, layout: _Layout) -> list[dict[str, Any]]:
    cols, obs = episode.columns, episode.observation
    t0 = float(cols["t_monotonic_s"][0])
    frames = []
    for t in range(episode.n_ticks):
        frame: dict[str, Any] = {
            lf.ACTION: cols["training_target"][t].astype(np.float32),
            "task": episode.header.task,
        }
        if layout.state_keys:
            frame[lf.STATE] = np.concatenate([obs[k][t] for k in layout.state_keys]).astype(np.float32)
        if layout.env_keys:
            frame[lf.ENV_STATE] = np.concatenate([obs[k][t] for k in layout.env_keys]).astype(np.float32)
        for key in layout.camera_keys:
            frame[lf.camera_feature(key)] = np.asarray(obs[key][t], dtype=np.uint8)
        for name in lf.ACTION_FIELDS:
            frame[lf.feature(name)] = cols[name][t].astype(np.float32)
        for name in lf.GROUP_FIELDS:
            dtype = np.bool_ if name == "intervening" else np.float32
            frame[lf.feature(name)] = cols[name][t].astype(dtype)
        for name in lf.FLAG_FIELDS:
            frame[lf.feature(name)] = np.array([bool(cols[name][t])])
        frame[lf.feature("confidence")] = np.array([cols["confidence"][t]], np.float32)
        frame[lf.feature(lf.TIME_FIELD)] = np.array([float(cols["t_monotonic_s"][t]) - t0], np.float32)
        frames.append(frame)
    return frames


def _choose(config: LeRobotExportConfig) -> tuple[list[Path], _Layout, int, list[str]]:
    """The episodes to export, their shared layout and fps, and what is skipped (headers only)."""
    chosen: list[Path] = []
    skipped: list[str] = []
    layout: _Layout | None = None
    rates: set[float] = set()
    for path in episode_paths(config.episode_dirs):
        try:
            header, footer = read_header_footer(path)
        except (OSError, ValueError) as exc:
            raise LeRobotExportError(f"{path}: not a readable episode ({exc})") from exc
        if header.source.value not in config.sources:
            continue
        if footer is None and not config.allow_interrupted:
            raise LeRobotExportError(
                f"{path}: the episode was cut (no footer: a crash or a torn write); pass "
                "--allow-interrupted to export its good ticks, or leave it out"
            )
        if footer is not None and footer.n_ticks == 0:
            skipped.append(f"{path}: no ticks")
            continue
        if layout is None:
            layout = _Layout.of(header, path, config.environment_state_keys)
        layout.check(header, path)
        rates.add(float(header.control_rate_hz))
        chosen.append(path)
    if layout is None:
        raise LeRobotExportError(f"no episodes of sources {list(config.sources)} with ticks to export")
    fps = config.fps
    if fps is None:
        if len(rates) != 1:
            raise LeRobotExportError(f"the episodes' control rates differ ({sorted(rates)} Hz); pass --fps")
        rate = rates.pop()
        if not math.isclose(rate, round(rate), abs_tol=1e-6):
            raise LeRobotExportError(f"control rate {rate} Hz is not a whole number; pass --fps")
        fps = round(rate)
    return chosen, layout, fps, skipped


def export_lerobot(config: LeRobotExportConfig) -> LeRobotExportSummary:
    """Write ``config.output_root`` (see the module docstring)."""
    root = Path(config.output_root)
    if root.exists():
        raise LeRobotExportError(f"output root {root} already exists; choose a new folder")
    paths, layout, fps, skipped = _choose(config)
    from policy_worker.lerobot_runtime import import_lerobot

    import_lerobot()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    class _Writer(LeRobotDataset):  # type: ignore[misc]
        """LeRobot's writer, adding our episode-level columns to its episode table."""

        episode_columns: dict[str, Any] = {}  # noqa: RUF012 - set before each save_episode

        def _save_episode_data(self, episode_buffer: dict[str, Any]) -> dict[str, Any]:
            metadata: dict[str, Any] = super()._save_episode_data(episode_buffer)
            metadata.update(self.episode_columns)
            return metadata

    writer = _Writer.create(
        config.repo_id,
        fps,
        layout.features(config.image_encoding),
        root=root,
        robot_type=config.robot_type,
        use_videos=config.image_encoding == "video",
        vcodec=config.vcodec,
    )
    n_episodes = n_frames = 0
    try:
        for path in paths:
            episode = read_episode(path)
            if episode.n_ticks == 0:
                skipped.append(f"{path}: no ticks")
                continue
            for frame in _frames(episode, layout):
                writer.add_frame(frame)
            writer.episode_columns = _episode_columns(episode)
            writer.save_episode(parallel_encoding=False)
            n_episodes += 1
            n_frames += episode.n_ticks
    finally:
        writer.finalize()
    if n_episodes == 0:
        raise LeRobotExportError("every chosen episode was empty: nothing exported")
    log.info("exported %d episodes (%d frames) to %s", n_episodes, n_frames, root)
    return LeRobotExportSummary(root, n_episodes, n_frames, fps, tuple(skipped))
