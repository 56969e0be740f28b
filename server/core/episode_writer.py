"""Appending episodes: the recorder's ``EpisodeWriter`` and ``append_footer`` after a crash.

The format is ``server.core.episode_format``'s. Every write is one whole record or cut back
(``server.core.episode_records``); a block is written at least every ``flush_interval_s``
(``EpisodeWriter.due``), so a ``kill -9`` loses under a second; nothing rewrites earlier bytes.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from server.core.episode_columns import stack_ticks, validate_tick
from server.core.episode_format import (
    EPISODE_SUFFIX,
    Episode,
    EpisodeFooter,
    EpisodeFormatError,
    EpisodeHeader,
    TickRecord,
    footer_to_wire,
    header_to_wire,
    validate_footer,
    validate_header,
)
from server.core.episode_reader import read_episode
from server.core.episode_records import RecordFile, encode_record


class EpisodeWriter:
    """Appends one episode. Not thread-safe: one owner (a recorder thread) calls it.

    Every write is whole or cut back (``RecordWriteError``, an ``OSError``): after a failed
    ``flush`` the ticks stay pending and the next ``flush`` retries them.
    """

    def __init__(self, path: Path, header: EpisodeHeader, flush_interval_s: float = 1.0) -> None:
        if path.suffix != EPISODE_SUFFIX:
            raise EpisodeFormatError(f"episode files end in {EPISODE_SUFFIX}: {path}")
        validate_header(header)
        record = encode_record({"kind": "header", **header_to_wire(header)})
        if path.exists():
            raise EpisodeFormatError(f"refusing to overwrite an existing episode: {path}")
        self.path = path
        self.header = header
        self.flush_interval_s = flush_interval_s
        self._pending: list[TickRecord] = []
        self._n_ticks = 0
        self._closed = False
        self._last_flush_s: float | None = None
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = RecordFile(path)
        try:
            self._file.append(record)
        except BaseException:
            self._file.close_and_remove_if_empty()  # nothing was recorded: leave no empty file
            raise

    @property
    def n_ticks(self) -> int:
        """Ticks appended, written or pending."""
        return self._n_ticks + len(self._pending)

    @property
    def n_ticks_on_disk(self) -> int:
        """Ticks in complete, fsynced records."""
        return self._n_ticks

    @property
    def n_pending(self) -> int:
        return len(self._pending)

    def append(self, tick: TickRecord) -> None:
        if self._closed:
            raise EpisodeFormatError("episode already closed")
        header = self.header
        validate_tick(
            tick,
            header.action_dim,
            header.observation_shapes,
            len(header.group_names),
            header.camera_keys,
            header.sim_state_dim,
        )
        self._pending.append(tick)

    def due(self, now_s: float) -> bool:
        """Whether a flush is due at monotonic time ``now_s`` (in seconds)."""
        if not self._pending:
            return False
        if self._last_flush_s is None:
            self._last_flush_s = now_s
        return now_s - self._last_flush_s >= self.flush_interval_s

    def flush(self, now_s: float | None = None) -> None:
        """Write the pending ticks as one block (fsynced); on failure they stay pending."""
        if self._pending:
            header = self.header
            sim_state = header.sim_state_dim > 0
            block = stack_ticks(self._pending, header.camera_keys, header.image_quality, sim_state)
            self._file.append(encode_record({"kind": "ticks", **block}))
            self._n_ticks += len(self._pending)
            self._pending = []
        if now_s is not None:
            self._last_flush_s = now_s

    def close(self, footer: EpisodeFooter) -> None:
        """Flush, append the footer and close; on failure the writer stays open for a retry."""
        if self._closed:
            return
        validate_footer(footer)
        self.flush()
        self._file.append(encode_record({"kind": "footer", **footer_to_wire(footer, self._n_ticks)}))
        self._file.close()
        self._closed = True

    def abandon(self) -> None:
        """Flush what is there and close without a footer (the episode reads as interrupted)."""
        if not self._closed:
            try:
                self.flush()
            finally:
                self._file.close()
                self._closed = True

    def fail(self, footer: EpisodeFooter) -> int:
        """Close after a failure, keeping what can be kept; never raises. Returns the ticks on disk.

        Tries to flush the pending ticks, then to append ``footer`` (its reason says why); the
        file always ends at its last good record.
        """
        if self._closed:
            return self._n_ticks
        self._closed = True
        try:
            try:
                self.flush()
            except Exception:  # the pending ticks cannot be written: keep what is on disk
                self._pending = []
            with contextlib.suppress(Exception):
                wire = footer_to_wire(footer, self._n_ticks)
                self._file.append(encode_record({"kind": "footer", **wire}))
        finally:
            with contextlib.suppress(Exception):
                self._file.close()
        return self._n_ticks


def append_footer(path: Path, footer: EpisodeFooter) -> Episode:
    """Close an interrupted episode (after a crash): cut a torn tail, then append a footer."""
    episode = read_episode(path)
    if episode.footer is not None:
        raise EpisodeFormatError(f"episode already has a footer: {path}")
    good_bytes = path.stat().st_size - episode.truncated_bytes
    wire = footer_to_wire(footer, episode.n_ticks)
    with open(path, "r+b") as file:
        file.truncate(good_bytes)
        file.seek(good_bytes)
        file.write(encode_record({"kind": "footer", **wire}))
        file.flush()
        os.fsync(file.fileno())
    return read_episode(path)
