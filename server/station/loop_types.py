"""Plain types the control loop reports through: per-tick timing, the observer, episode bookkeeping."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from server.core.episode_format import EpisodeHeader
from server.station.thread_usage import ZERO_USAGE, ThreadUsage


@dataclass(frozen=True)
class TickStats:
    """Timing of one tick, for metrics (seconds)."""

    lateness_s: float
    interval_s: float  # since the previous tick started
    work_s: float
    overrun: bool
    missed_ticks: int
    in_episode: bool
    policy_available: bool
    policy_latency_s: float | None  # a chunk reply arrived this tick after this long
    input_to_command_s: float | None  # for the first tick that applied a new operator input
    # what the loop thread used during ``work_s``: ``work_s - work_usage.cpu_s`` is time it was not
    # running (see server.station.thread_usage for how to read the counters)
    work_usage: ThreadUsage = ZERO_USAGE
    camera_ages_s: tuple[tuple[str, float], ...] = ()  # (camera, age of the frame used [s]) per camera
    stale_cameras: tuple[str, ...] = ()  # cameras that were stale this tick

    @property
    def off_cpu_s(self) -> float:
        return max(0.0, self.work_s - self.work_usage.cpu_s)


class TickObserver(Protocol):
    def on_tick(self, stats: TickStats) -> None: ...


@dataclass
class EpisodeRun:
    """Bookkeeping of the running episode (loop thread only)."""

    header: EpisodeHeader
    path: Path
    n_ticks: int = 0
    n_unavailable: int = 0
    n_overruns: int = 0
    hold_reasons: set[str] = field(default_factory=set)
    checkpoint_ids: list[str] = field(default_factory=list)  # of the chunks executed, first use order
    n_camera_stale: int = 0  # ticks held because a camera was stale

    def footer_metadata(self, cameras: bool) -> dict[str, Any]:
        """The footer's metadata: hold and overrun counts, hold reasons, checkpoints executed."""
        metadata: dict[str, Any] = {
            "policy_unavailable_ticks": self.n_unavailable,
            "overruns": self.n_overruns,
        }
        if cameras:
            metadata["camera_stale_ticks"] = self.n_camera_stale
        if self.hold_reasons:
            metadata["hold_reasons"] = sorted(self.hold_reasons)
        metadata["checkpoint_ids"] = list(self.checkpoint_ids)
        return metadata

    def summary(self, reason: str, kind: str, success: bool | None, highest: int | None) -> EpisodeSummary:
        """The summary of the episode ended for ``reason`` (``kind``: stopped, interrupted, failed)."""
        return EpisodeSummary(
            self.header.episode_id,
            self.path,
            self.n_ticks,
            interrupted=kind == "interrupted",
            reason=reason,
            policy_unavailable_ticks=self.n_unavailable,
            overruns=self.n_overruns,
            success=success,
            highest_subtask=highest,
            failed=kind == "failed",
        )


@dataclass(frozen=True)
class EpisodeSummary:
    episode_id: str
    path: Path
    n_ticks: int
    interrupted: bool
    reason: str
    policy_unavailable_ticks: int = 0
    overruns: int = 0
    success: bool | None = None
    highest_subtask: int | None = None
    failed: bool = False  # the recorder failed: ``n_ticks`` are the ticks its file holds
