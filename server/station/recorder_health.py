"""The recorder's configuration, its health report, the checks behind it, and start-up recovery.

The recorder is healthy when its thread runs, no write is failing, its last self-check passed and
the recording disk has at least ``min(min_free_bytes, min_free_fraction * disk size)`` free. The
self-check writes a one-tick probe episode next to the recordings, reads it back and removes it:
it runs when the recorder starts and after every failure, so a recorder that failed for a reason
that is still there (a full or read-only disk, a broken encoder) keeps refusing new episodes.
At start-up :func:`recover_interrupted` closes every episode left without a footer by a crash.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np

from server.core.episode_format import (
    EPISODE_SUFFIX,
    EpisodeFooter,
    EpisodeFormatError,
    EpisodeHeader,
    EpisodeSource,
    TickRecord,
)
from server.core.episode_reader import read_episode
from server.core.episode_writer import EpisodeWriter, append_footer

log = logging.getLogger(__name__)
PROBE_PREFIX: Final = ".recorder-probe-"  # never a valid episode id (ids cannot start with ".")


@dataclass(frozen=True)
class RecorderConfig:
    """Disk guards of the recorder.

    ``min_free_bytes`` / ``min_free_fraction``: the recording disk is "low" below the smaller of
    the two (200 MB or 1 % of the disk by default); new episodes are refused while it is.
    ``max_unwritten_s``: how long a failing write (a full disk) is retried, the episode's ticks
    held in memory, before the episode ends as failed. ``probe_interval_s``: how often an
    unhealthy recorder repeats its self-check.
    """

    min_free_bytes: int = 200 * 1024 * 1024
    """Free bytes below which the recording disk is low (with min_free_fraction)."""
    min_free_fraction: float = 0.01
    """Free fraction of the disk below which it is low, in [0, 1)."""
    max_unwritten_s: float = 60.0
    """How long a failing write is retried before the episode ends as failed [s]."""
    probe_interval_s: float = 2.0
    """How often an unhealthy recorder repeats its self-check [s]."""
    disk_check_interval_s: float = 1.0
    """How often the free space is measured [s]."""

    def __post_init__(self) -> None:
        if self.min_free_bytes < 0:
            raise ValueError(f"min_free_bytes must be >= 0, got {self.min_free_bytes}")
        if not (math.isfinite(self.min_free_fraction) and 0.0 <= self.min_free_fraction < 1.0):
            raise ValueError(f"min_free_fraction must be in [0, 1), got {self.min_free_fraction}")
        for name in ("max_unwritten_s", "probe_interval_s", "disk_check_interval_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")

    def low_space_bytes(self, total_bytes: int) -> int:
        """Below this many free bytes the disk is low."""
        return int(min(self.min_free_bytes, self.min_free_fraction * total_bytes))


@dataclass(frozen=True)
class RecorderHealth:
    """What the recorder reports to ``/healthz``, ``/metrics`` and the station snapshot."""

    ok: bool
    reasons: tuple[str, ...]  # why it is not ok; empty when ok
    disk_full: bool  # a write is failing for lack of space (retried while it lasts)
    free_bytes: int | None  # free on the recording disk (None: unknown)
    pending_ticks: int  # ticks held in memory, waiting for the disk
    n_failed_episodes: int
    n_write_errors: int  # failed write attempts (each retry counts)
    last_failure: str  # the last failed episode and why ("" if none since the last clean start)

    @property
    def banner(self) -> str:
        """One line for the operator page: the problems now, else the last failure ("" if none)."""
        return "; ".join(self.reasons) or self.last_failure


def disk_space(directory: Path) -> tuple[int, int] | None:
    """(free, total) bytes of the filesystem holding ``directory``; None if it cannot be read."""
    try:
        stats = os.statvfs(directory)
    except OSError:
        return None
    return stats.f_bavail * stats.f_frsize, stats.f_blocks * stats.f_frsize


def describe_low_space(free_bytes: int, threshold_bytes: int, directory: Path) -> str:
    return (
        f"recording disk low: {free_bytes / 1e6:.1f} MB free for {directory}, needs "
        f"{threshold_bytes / 1e6:.1f} MB (RecorderConfig.min_free_bytes / min_free_fraction)"
    )


def self_check(directory: Path) -> str:
    """Write, read back and remove a one-tick probe episode in ``directory``; "" when all works."""
    path = directory / f"{PROBE_PREFIX}{os.getpid()}{EPISODE_SUFFIX}"
    try:
        directory.mkdir(parents=True, exist_ok=True)  # a recording folder removed under us comes back
        if path.exists():
            path.unlink()
        header = EpisodeHeader(
            episode_id="recorder-probe",
            source=EpisodeSource.COLLECTION,
            task="probe",
            mode="probe",
            action_dim=1,
            group_names=("g",),
            observation_shapes={"x": (1,)},
            control_rate_hz=1.0,
            created_unix_s=time.time(),
        )
        one, flag = np.zeros(1), np.zeros(1, dtype=bool)
        tick = TickRecord(
            0, 0.0, 0.0, {"x": one}, one, False, one, True, one, one, one, one, one, one, one, flag, 1.0
        )
        writer = EpisodeWriter(path, header)
        try:
            writer.append(tick)
            writer.close(EpisodeFooter(n_ticks=1, ended_unix_s=time.time(), reason="probe"))
        finally:
            writer.fail(
                EpisodeFooter(n_ticks=0, ended_unix_s=time.time(), reason="probe")
            )  # no-op once closed
        episode = read_episode(path)
        if episode.n_ticks != 1 or episode.footer is None:
            return f"the probe episode read back with {episode.n_ticks} ticks and footer {episode.footer}"
    except Exception as exc:  # any failure is the answer
        return f"{type(exc).__name__}: {exc}"
    finally:
        with contextlib.suppress(OSError):
            path.unlink(missing_ok=True)
    return ""


def remove_stale_probes(directory: Path) -> None:
    """Probe files left by a process that died during its self-check. A probe of a live process
    is left alone: several recorders may share one folder (evaluation workers do), and removing
    another's probe mid-check would fail that check."""
    for path in directory.glob(f"{PROBE_PREFIX}*{EPISODE_SUFFIX}"):
        pid_text = path.name.removeprefix(PROBE_PREFIX).removesuffix(EPISODE_SUFFIX)
        if pid_text.isdigit() and int(pid_text) != os.getpid() and _process_alive(int(pid_text)):
            continue
        with contextlib.suppress(OSError):
            path.unlink()


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def recover_interrupted(directory: Path) -> list[Path]:
    """Mark every episode under ``directory`` that has no footer as interrupted.

    Returns the paths it closed. Files with a footer are never opened for writing; a file whose
    header cannot be read is left alone (and logged) rather than guessed at.
    """
    closed: list[Path] = []
    if not directory.exists():
        return closed
    for path in sorted(directory.rglob(f"*{EPISODE_SUFFIX}")):
        if path.name.startswith(PROBE_PREFIX):
            continue
        try:
            episode = read_episode(path)
            if episode.footer is not None:
                continue
            append_footer(path, EpisodeFooter(n_ticks=0, ended_unix_s=time.time(), reason="interrupted"))
        except (EpisodeFormatError, OSError) as exc:
            log.warning("cannot recover episode %s: %s", path, exc)
            continue
        closed.append(path)
    return closed
