"""Real stand-ins for the lab tests: a station that records real episode files, synthetic episodes.

``StandInStation`` implements what the lab routers use of ``server.station.station.Station`` and writes
genuine ``server.core.episode_format`` files (a few deterministic ticks per episode), so stop,
discard, export and fine-tuning read real data.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from server.core.episode_format import EpisodeFooter, EpisodeHeader, EpisodeSource, TickRecord
from server.core.episode_writer import EpisodeWriter

OBS_SHAPES = {"robot0_eef_pos": (3,), "object-state": (6,)}
GROUPS = ("xy", "z", "rot")
ACTION_DIM = 7


class StandInStationError(RuntimeError):
    """Like ``server.station.station.StationError``: a request the station cannot carry out."""


@dataclass(frozen=True)
class Summary:
    episode_id: str
    path: Path
    n_ticks: int
    interrupted: bool
    reason: str
    success: bool | None = None
    highest_subtask: int | None = None


@dataclass(frozen=True)
class Event:
    kind: str
    episode_id: str
    path: Path
    n_ticks: int = 0
    reason: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)


def synthetic_tick(
    index: int, rng: np.random.Generator, intervening: bool, shapes: dict[str, tuple[int, ...]] | None = None
) -> TickRecord:
    human = rng.uniform(-1, 1, ACTION_DIM) if intervening else np.zeros(ACTION_DIM)
    policy = rng.uniform(-1, 1, ACTION_DIM)
    alpha = np.full(len(GROUPS), 0.3 if intervening else 1.0)
    blended = np.clip(0.5 * (human + policy), -1, 1) if intervening else policy
    return TickRecord(
        tick=index,
        t_monotonic_s=index / 30.0,
        t_wall_s=1_700_000_000.0 + index / 30.0,
        observation={k: rng.normal(size=s) for k, s in (shapes or OBS_SHAPES).items()},
        human_action=human,
        human_present=intervening,
        policy_action=policy,
        policy_available=True,
        blended_action=blended,
        executed_action=blended,
        training_target=blended,
        similarity=rng.uniform(-1, 1, len(GROUPS)),
        magnitude=rng.uniform(0, 1, len(GROUPS)),
        alpha_target=alpha,
        alpha=alpha,
        intervening=np.full(len(GROUPS), intervening),
        confidence=float(rng.uniform()),
    )


def header(
    episode_id: str,
    source: EpisodeSource,
    mode: str = "blendagger",
    seed: int | None = 0,
    metadata: dict[str, Any] | None = None,
    task: str = "lift",
    shapes: dict[str, tuple[int, ...]] | None = None,
) -> EpisodeHeader:
    return EpisodeHeader(
        episode_id=episode_id,
        source=source,
        task=task,
        mode=mode,
        action_dim=ACTION_DIM,
        group_names=GROUPS,
        observation_shapes=dict(shapes or OBS_SHAPES),
        control_rate_hz=30.0,
        seed=seed,
        metadata=metadata or {},
    )


def write_synthetic_episode(
    path: Path,
    n_ticks: int,
    seed: int,
    source: EpisodeSource = EpisodeSource.COLLECTION,
    reason: str | None = "stopped",
    success: bool | None = None,
    shapes: dict[str, tuple[int, ...]] | None = None,
) -> Path:
    """A real episode file: interventions on ticks 5..14 of every 20. ``reason=None``: no footer."""
    rng = np.random.default_rng(seed)
    writer = EpisodeWriter(path, header(path.stem, source, seed=seed, shapes=shapes))
    for i in range(n_ticks):
        writer.append(synthetic_tick(i, rng, intervening=5 <= i % 20 < 15, shapes=shapes))
    if reason is None:
        writer.abandon()
    else:
        writer.close(EpisodeFooter(n_ticks=n_ticks, ended_unix_s=0.0, reason=reason, success=success))
    return path


class StandInRecorder:
    """Like ``server.station.recorder.Recorder``'s naming: where an episode's file lives."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory

    def path_for(self, episode_id: str) -> Path:
        return self.directory / f"{episode_id}.episode"


class StandInStation:
    """Records ``ticks_per_episode`` synthetic ticks per episode into ``directory``."""

    def __init__(
        self, directory: Path, ticks_per_episode: int = 25, shapes: dict[str, tuple[int, ...]] | None = None
    ) -> None:
        self.directory = directory
        self.recorder = StandInRecorder(directory)
        self.shapes = shapes
        self.ticks_per_episode = ticks_per_episode
        self.mode = "blendagger"
        self.modes_set: list[str] = []
        self.training_target = "blended"
        self.started: list[dict[str, Any]] = []
        self.refuse_start: str | None = None  # a reason: the next start_episode raises
        self._writer: EpisodeWriter | None = None
        self._listeners: list[Callable[[Event], None]] = []
        self._lock = threading.Lock()

    def path_for(self, episode_id: str) -> Path:
        return self.recorder.path_for(episode_id)

    def add_episode_listener(self, callback: Callable[[Event], None]) -> None:
        self._listeners.append(callback)

    def set_mode(self, name: str) -> None:
        if self._writer is not None:
            raise StandInStationError("cannot change the mode during an episode")
        self.mode = name
        self.modes_set.append(name)

    def set_training_target(self, target: str) -> None:
        if self._writer is not None:
            raise StandInStationError("cannot change the training target during an episode")
        self.training_target = target

    def start_episode(
        self, *, episode_id: str, task: str, seed: int | None, source: EpisodeSource, metadata: dict[str, Any]
    ) -> None:
        with self._lock:
            if self.refuse_start is not None:
                reason, self.refuse_start = self.refuse_start, None
                raise StandInStationError(reason)
            if self._writer is not None:
                raise StandInStationError("an episode is already running")
            path = self.path_for(episode_id)
            self._writer = EpisodeWriter(
                path, header(episode_id, source, self.mode, seed, metadata, task, self.shapes)
            )
            rng = np.random.default_rng(seed or 0)
            for i in range(self.ticks_per_episode):
                self._writer.append(synthetic_tick(i, rng, 5 <= i % 20 < 15, self.shapes))
            self._writer.flush()
            self.started.append({"episode_id": episode_id, "task": task, "seed": seed, "metadata": metadata})
        self._emit(Event("started", episode_id, path, metadata=metadata))

    def stop_episode(self, reason: str = "stopped") -> Summary:
        with self._lock:
            writer = self._writer
            if writer is None:
                raise StandInStationError("no episode is running")
            self._writer = None
            n = writer.n_ticks
            writer.close(EpisodeFooter(n_ticks=n, ended_unix_s=0.0, reason=reason))
        summary = Summary(
            writer.header.episode_id, writer.path, n, False, reason, success=True, highest_subtask=2
        )
        self._emit(Event("stopped", summary.episode_id, writer.path, n, reason))
        return summary

    def discard_episode(self) -> None:
        self.stop_episode(reason="discarded")

    def crash(self) -> Path:
        """Abandon the running episode without a footer, as a kill -9 would leave it."""
        with self._lock:
            writer = self._writer
            assert writer is not None
            self._writer = None
            writer.abandon()
            return writer.path

    @property
    def episode_running(self) -> bool:
        return self._writer is not None

    def _emit(self, event: Event) -> None:
        for listener in self._listeners:
            listener(event)
