"""The recorder: one thread that owns the open ``EpisodeWriter`` and does all episode disk I/O.

The control loop hands it ticks through a non-blocking queue; the thread appends them and
flushes (with fsync) whenever ``EpisodeWriter.due`` says so (at least every
``flush_interval_s`` <= 1 s), so a ``kill -9`` loses under a second of data. Episode listeners
are called from this thread once the file is in the state the event names (the header is on
disk for ``started``, the footer for ``stopped``), never from the control loop.

On startup :func:`recover_interrupted` closes every episode left without a footer by a crash
(``append_footer(reason="interrupted")``); it only ever touches files without a footer.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from server.core.episode_format import (
    EPISODE_SUFFIX,
    EpisodeFooter,
    EpisodeFormatError,
    EpisodeHeader,
    EpisodeWriter,
    TickRecord,
    append_footer,
    read_episode,
)

log = logging.getLogger(__name__)


class RecorderError(RuntimeError):
    """Base of recorder errors."""


@dataclass(frozen=True)
class EpisodeEvent:
    """What listeners hear: ``kind`` is "started", "stopped" or "interrupted"."""

    kind: str
    episode_id: str
    path: Path
    n_ticks: int = 0
    reason: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)


EpisodeListener = Callable[[EpisodeEvent], None]


@dataclass(frozen=True)
class _Open:
    path: Path
    header: EpisodeHeader


@dataclass(frozen=True)
class _Close:
    footer: EpisodeFooter
    kind: str  # the event kind to emit


@dataclass(frozen=True)
class _Barrier:
    done: threading.Event


_Item = _Open | TickRecord | _Close | _Barrier | None


def recover_interrupted(directory: Path) -> list[Path]:
    """Mark every episode under ``directory`` that has no footer as interrupted.

    Returns the paths it closed. Files with a footer are never opened for writing; a file whose
    header cannot be read is left alone (and logged) rather than guessed at.
    """
    closed: list[Path] = []
    if not directory.exists():
        return closed
    for path in sorted(directory.rglob(f"*{EPISODE_SUFFIX}")):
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


class Recorder:
    """Owns the episode writer on its own thread; every method is non-blocking except ``sync``."""

    def __init__(self, directory: Path, flush_interval_s: float = 1.0) -> None:
        self.directory = directory
        self.flush_interval_s = flush_interval_s
        self._queue: queue.SimpleQueue[_Item] = queue.SimpleQueue()
        self._listeners: list[EpisodeListener] = []
        self._thread: threading.Thread | None = None
        self._writer: EpisodeWriter | None = None
        self.n_errors = 0
        self.last_error = ""

    def add_listener(self, listener: EpisodeListener) -> None:
        self._listeners.append(listener)

    def start(self) -> list[Path]:
        """Recover interrupted episodes, then start the thread. Returns the recovered paths."""
        self.directory.mkdir(parents=True, exist_ok=True)
        recovered = recover_interrupted(self.directory)
        for path in recovered:
            episode_id = path.name.removesuffix(EPISODE_SUFFIX)
            self._emit(EpisodeEvent("interrupted", episode_id, path, reason="interrupted"))
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
            self._thread.start()
        return recovered

    def close(self) -> None:
        """Drain the queue and stop; an open episode is closed as interrupted."""
        if self._thread is None:
            return
        self._queue.put(None)
        self._thread.join(timeout=30.0)
        self._thread = None

    # ---------------------------------------------------------------- producer side

    def path_for(self, episode_id: str) -> Path:
        return self.directory / f"{episode_id}{EPISODE_SUFFIX}"

    def open(self, header: EpisodeHeader) -> Path:
        path = self.path_for(header.episode_id)
        if path.exists():
            raise RecorderError(f"episode {header.episode_id!r} already exists at {path}; pick a new id")
        self._queue.put(_Open(path, header))
        return path

    def append(self, tick: TickRecord) -> None:
        self._queue.put(tick)

    def finish(self, footer: EpisodeFooter, kind: str = "stopped") -> None:
        self._queue.put(_Close(footer, kind))

    def sync(self, timeout_s: float = 10.0) -> bool:
        """Wait until everything queued so far is processed (tests, shutdown)."""
        if self._thread is None:
            self._drain_inline()
            return True
        done = threading.Event()
        self._queue.put(_Barrier(done))
        return done.wait(timeout_s)

    # ---------------------------------------------------------------- the thread

    def _run(self) -> None:
        while True:
            timeout = self.flush_interval_s / 4
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                item = _Barrier(threading.Event())  # a wake-up to check the flush clock
                item.done.set()
            if item is None:
                self._shutdown()
                return
            self._handle(item)

    def _drain_inline(self) -> None:
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if item is None:
                self._shutdown()
                return
            self._handle(item)

    def _handle(self, item: _Open | TickRecord | _Close | _Barrier) -> None:
        try:
            match item:
                case TickRecord():
                    if self._writer is not None:
                        self._writer.append(item)
                case _Open(path=path, header=header):
                    self._close_writer(EpisodeFooter(0, time.time(), reason="interrupted"), "interrupted")
                    self._writer = EpisodeWriter(path, header, self.flush_interval_s)
                    self._writer.flush(time.monotonic())
                    metadata = {**header.metadata, "source": header.source.value, "task": header.task}
                    self._emit(EpisodeEvent("started", header.episode_id, path, metadata=metadata))
                case _Close(footer=footer, kind=kind):
                    self._close_writer(footer, kind)
                case _Barrier(done=done):
                    done.set()
            writer = self._writer
            if writer is not None:
                now_s = time.monotonic()
                if writer.due(now_s):
                    writer.flush(now_s)
        except (EpisodeFormatError, OSError) as exc:
            self.n_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            log.error("recorder: %s", self.last_error)

    def _close_writer(self, footer: EpisodeFooter, kind: str) -> None:
        writer = self._writer
        if writer is None:
            return
        self._writer = None
        n_ticks = writer.n_ticks
        writer.close(footer)
        self._emit(
            EpisodeEvent(kind, writer.header.episode_id, writer.path, n_ticks, footer.reason, footer.metadata)
        )

    def _shutdown(self) -> None:
        self._close_writer(EpisodeFooter(0, time.time(), reason="interrupted"), "interrupted")

    def _emit(self, event: EpisodeEvent) -> None:
        for listener in list(self._listeners):
            try:
                listener(event)
            except Exception:  # a listener's bug must not stop recording
                log.exception("episode listener failed on %s", event)
