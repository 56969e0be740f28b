"""The recorder: one thread that owns the open ``EpisodeWriter`` and does all episode disk I/O.

The control loop hands it ticks through a non-blocking queue; the thread appends them and
flushes (with fsync) whenever ``EpisodeWriter.due`` says so (at least every
``flush_interval_s`` <= 1 s), so a ``kill -9`` loses under a second of data. Episode listeners
are called from this thread once the file is in the state the event names (the header is on
disk for ``started``, the footer for ``stopped``), never from the control loop.

The thread never dies of an episode's problem. A failed write (a full disk, an I/O error) is
cut back to the last good record and retried every ``flush_interval_s`` with the ticks held in
memory, for up to ``RecorderConfig.max_unwritten_s``; any other exception, or a write that keeps
failing, ends the episode as failed: the file keeps every good record (and a footer with reason
``recorder_failed`` when it can be written), listeners hear ``failed`` with the ticks on disk,
and the control loop ends the episode at its next tick (:meth:`Recorder.episode_failure`).
:meth:`Recorder.health` says whether new episodes can be recorded (see
``server.station.recorder_health``).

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
from typing import Any, Final

from server.core.episode_format import (
    EPISODE_SUFFIX,
    EpisodeFooter,
    EpisodeFormatError,
    EpisodeHeader,
    TickRecord,
)
from server.core.episode_records import RecordWriteError
from server.core.episode_writer import EpisodeWriter
from server.station.recorder_health import (
    RecorderConfig,
    RecorderHealth,
    describe_low_space,
    disk_space,
    recover_interrupted,
    remove_stale_probes,
    self_check,
)

log = logging.getLogger(__name__)
FAILED_REASON: Final = "recorder_failed"  # the footer reason of an episode the recorder failed
_KEEP_OUTCOMES: Final = 32


class RecorderError(RuntimeError):
    """Base of recorder errors."""


@dataclass(frozen=True)
class EpisodeEvent:
    """What listeners hear: ``kind`` is "started", "stopped", "interrupted" or "failed".

    ``n_ticks`` is what the file holds; for "failed", ``reason`` says why.
    """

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
    episode_id: str
    footer: EpisodeFooter
    kind: str  # the event kind to emit


@dataclass(frozen=True)
class _Barrier:
    done: threading.Event


_WAKE: Final = object()  # a queue timeout: check the flush clock
_Item = _Open | TickRecord | _Close | _Barrier | None


class Recorder:
    """Owns the episode writer on its own thread; every method is non-blocking except ``sync``."""

    def __init__(
        self, directory: Path, flush_interval_s: float = 1.0, config: RecorderConfig | None = None
    ) -> None:
        self.directory = directory
        self.flush_interval_s = flush_interval_s
        self.config = config or RecorderConfig()
        self._queue: queue.SimpleQueue[_Item] = queue.SimpleQueue()
        self._listeners: list[EpisodeListener] = []
        self._thread: threading.Thread | None = None
        self._writer: EpisodeWriter | None = None
        self._closing: _Close | None = None  # a close whose footer could not be written yet
        self._retry_at_s = 0.0
        self._write_error = ""  # the failing write's error, while it is retried
        self._write_error_since_s: float | None = None
        self._disk_full = False
        self._check_error = "not checked yet"  # "" once the self-check passed
        self._next_check_s = 0.0
        self._disk: tuple[int, int] | None = None  # (free, total) bytes
        self._next_disk_s = 0.0
        self._dead = ""
        self._lock = threading.Lock()  # guards the two maps below (the loop thread reads them)
        self._failures: dict[str, str] = {}  # episode id -> why it failed (the newest few)
        self._outcomes: dict[str, tuple[str, int]] = {}  # episode id -> (event kind, ticks on disk)
        self.n_failed_episodes = 0
        self.n_write_errors = 0
        self.last_failure = ""

    def add_listener(self, listener: EpisodeListener) -> None:
        self._listeners.append(listener)

    def start(self) -> list[Path]:
        """Recover interrupted episodes, then start the thread. Returns the recovered paths."""
        self.directory.mkdir(parents=True, exist_ok=True)
        remove_stale_probes(self.directory)
        recovered = recover_interrupted(self.directory)
        for path in recovered:
            episode_id = path.name.removesuffix(EPISODE_SUFFIX)
            self._emit(EpisodeEvent("interrupted", episode_id, path, reason="interrupted"))
        self._run_checks(time.monotonic())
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
        with self._lock:
            self._failures.pop(header.episode_id, None)  # an earlier try of this id failed
        self._queue.put(_Open(path, header))
        return path

    def append(self, tick: TickRecord) -> None:
        self._queue.put(tick)

    def finish(self, footer: EpisodeFooter, kind: str = "stopped", episode_id: str = "") -> None:
        """Close the episode ``episode_id`` ("" for whichever is open)."""
        self._queue.put(_Close(episode_id, footer, kind))

    def sync(self, timeout_s: float = 10.0) -> bool:
        """Wait until everything queued so far is processed (tests, shutdown)."""
        if self._thread is None:
            self._drain_inline()
            return True
        done = threading.Event()
        self._queue.put(_Barrier(done))
        return done.wait(timeout_s)

    # ---------------------------------------------------------------- state, any thread

    def episode_failure(self, episode_id: str) -> str | None:
        """Why recording ``episode_id`` failed, or None while it is fine."""
        if self._thread is not None and not self._thread.is_alive():
            return f"recorder thread stopped: {self._dead or 'unknown reason'}"
        with self._lock:
            return self._failures.get(episode_id)

    def outcome(self, episode_id: str) -> tuple[str, int] | None:
        """(event kind, ticks on disk) once ``episode_id`` is closed or failed, else None."""
        with self._lock:
            return self._outcomes.get(episode_id)

    def health(self) -> RecorderHealth:
        reasons: list[str] = []
        if self._thread is None:
            reasons.append("the recorder is not started")
        elif not self._thread.is_alive():
            reasons.append(f"recorder thread stopped: {self._dead or 'unknown reason'}")
        writer = self._writer
        if self._write_error:
            since = self._write_error_since_s or time.monotonic()
            pending = writer.n_pending if writer is not None else 0
            reasons.append(
                f"cannot write episode {writer.header.episode_id if writer else '?'}: {self._write_error}; "
                f"{pending} ticks held in memory for {time.monotonic() - since:.0f} s "
                f"(the episode fails after {self.config.max_unwritten_s:.0f} s)"
            )
        if self._check_error:
            reasons.append(f"the recorder waits for its self-check to pass: {self._check_error}")
        disk = self._disk
        if disk is not None and disk[0] < self.config.low_space_bytes(disk[1]):
            reasons.append(describe_low_space(disk[0], self.config.low_space_bytes(disk[1]), self.directory))
        return RecorderHealth(
            ok=not reasons,
            reasons=tuple(reasons),
            disk_full=self._disk_full or (disk is not None and disk[0] == 0),
            free_bytes=disk[0] if disk is not None else None,
            pending_ticks=writer.n_pending if writer is not None else 0,
            n_failed_episodes=self.n_failed_episodes,
            n_write_errors=self.n_write_errors,
            last_failure=self.last_failure,
        )

    # ---------------------------------------------------------------- the thread

    def _run(self) -> None:
        try:
            while True:
                try:
                    item: object = self._queue.get(timeout=self.flush_interval_s / 4)
                except queue.Empty:
                    item = _WAKE
                if item is None:
                    self._shutdown()
                    return
                self._handle(item)
        except BaseException as exc:  # only a bug of this class gets here; health() reports it
            self._dead = f"{type(exc).__name__}: {exc}"
            log.critical("recorder thread stopped: %s", self._dead, exc_info=True)
            raise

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

    def _handle(self, item: object) -> None:
        try:
            match item:
                case TickRecord():
                    if self._writer is not None and self._closing is None:
                        self._writer.append(item)
                case _Open():
                    self._open(item)
                case _Close():
                    writer = self._writer
                    if writer is not None and item.episode_id in ("", writer.header.episode_id):
                        self._closing = item
                        self._try_close(time.monotonic())
                case _Barrier(done=done):
                    done.set()
            self._service(time.monotonic())
        except Exception as exc:  # whatever it is, the episode fails and the thread goes on
            self._fail_current(f"{type(exc).__name__}: {exc}")

    def _open(self, item: _Open) -> None:
        if self._writer is not None:  # a new episode before the last one was closed
            if self._closing is None:
                self._closing = _Close("", EpisodeFooter(0, time.time(), reason="interrupted"), "interrupted")
            self._try_close(time.monotonic())
            if self._writer is not None:
                self._fail_current(f"still not closed when episode {item.header.episode_id} started")
        episode_id = item.header.episode_id
        problem = "; ".join(self.health().reasons)
        try:
            if problem:
                raise RecorderError(f"the recorder is not healthy: {problem}")
            writer = EpisodeWriter(item.path, item.header, self.flush_interval_s)
        except Exception as exc:  # nothing was recorded (no file is left behind)
            if isinstance(exc, OSError):
                self.n_write_errors += 1
            if not isinstance(exc, RecorderError | EpisodeFormatError):
                self._check_error = f"not re-checked since {type(exc).__name__}: {exc}"
                self._next_check_s = 0.0
            self._record_failure(episode_id, f"{type(exc).__name__}: {exc}", 0, item.path, emit=False)
            return
        self._writer = writer
        self.last_failure = ""
        header = item.header
        metadata = {**header.metadata, "source": header.source.value, "task": header.task}
        self._emit(EpisodeEvent("started", episode_id, item.path, metadata=metadata))

    def _try_close(self, now_s: float) -> None:
        writer, closing = self._writer, self._closing
        if writer is None or closing is None:
            return
        try:
            writer.close(closing.footer)
        except RecordWriteError as exc:  # retried by _service while the disk recovers
            self._note_write_error(exc, now_s)
            return
        self._writer = None
        self._closing = None
        self._clear_write_error()
        n_ticks = writer.n_ticks_on_disk
        self._remember(writer.header.episode_id, closing.kind, n_ticks)
        footer = closing.footer
        self._emit(
            EpisodeEvent(
                closing.kind, writer.header.episode_id, writer.path, n_ticks, footer.reason, footer.metadata
            )
        )

    def _service(self, now_s: float) -> None:
        """Flush when due, retry a failing write, give up on one that fails too long, run checks."""
        writer = self._writer
        if writer is not None and now_s >= self._retry_at_s:
            if self._closing is not None:
                self._try_close(now_s)
            elif writer.due(now_s) or self._write_error:
                try:
                    writer.flush(now_s)
                    self._clear_write_error()
                except RecordWriteError as exc:
                    self._note_write_error(exc, now_s)
        since = self._write_error_since_s
        if self._writer is not None and since is not None and now_s - since > self.config.max_unwritten_s:
            self._fail_current(f"could not write for {now_s - since:.0f} s: {self._write_error}")
        self._run_checks(now_s)

    def _run_checks(self, now_s: float) -> None:
        if now_s >= self._next_disk_s:
            self._next_disk_s = now_s + self.config.disk_check_interval_s
            self._disk = disk_space(self.directory)
        if self._check_error and self._writer is None and now_s >= self._next_check_s:
            self._next_check_s = now_s + self.config.probe_interval_s
            self._check_error = self_check(self.directory)
            if not self._check_error:
                self._disk_full = False

    def _note_write_error(self, exc: RecordWriteError, now_s: float) -> None:
        self.n_write_errors += 1
        self._write_error = str(exc)
        self._disk_full = exc.disk_full
        if self._write_error_since_s is None:
            self._write_error_since_s = now_s
        self._retry_at_s = now_s + self.flush_interval_s
        log.error("recorder: %s", exc)

    def _clear_write_error(self) -> None:
        if self._write_error:
            log.warning("recorder: writing works again after %s", self._write_error)
        self._write_error = ""
        self._write_error_since_s = None
        self._disk_full = False
        self._retry_at_s = 0.0

    def _fail_current(self, reason: str) -> None:
        """End the open episode as failed (keeping what is on disk); then re-check the recorder."""
        log.error("recorder: %s", reason)
        self._check_error = f"not re-checked since {reason}"
        self._next_check_s = 0.0
        writer = self._writer
        self._writer = None
        self._closing = None
        self._clear_write_error()
        if writer is None:
            return
        footer = EpisodeFooter(0, time.time(), reason=FAILED_REASON, metadata={"failure": reason[:2000]})
        n_ticks = writer.fail(footer)
        self._record_failure(writer.header.episode_id, reason, n_ticks, writer.path, emit=True)

    def _record_failure(self, episode_id: str, reason: str, n_ticks: int, path: Path, *, emit: bool) -> None:
        self.n_failed_episodes += 1
        self.last_failure = f"recording of episode {episode_id} failed: {reason}"
        with self._lock:
            self._failures[episode_id] = reason
            while len(self._failures) > _KEEP_OUTCOMES:
                self._failures.pop(next(iter(self._failures)))
        self._remember(episode_id, "failed", n_ticks)
        if emit:
            self._emit(EpisodeEvent("failed", episode_id, path, n_ticks, reason))

    def _remember(self, episode_id: str, kind: str, n_ticks: int) -> None:
        with self._lock:
            self._outcomes[episode_id] = (kind, n_ticks)
            while len(self._outcomes) > _KEEP_OUTCOMES:
                self._outcomes.pop(next(iter(self._outcomes)))

    def _shutdown(self) -> None:
        if self._writer is None:
            return
        if self._closing is None:
            self._closing = _Close("", EpisodeFooter(0, time.time(), reason="interrupted"), "interrupted")
        try:
            self._try_close(time.monotonic())
        except Exception as exc:
            self._fail_current(f"{type(exc).__name__}: {exc}")
        if self._writer is not None:
            self._fail_current(f"could not close at shutdown: {self._write_error}")

    def _emit(self, event: EpisodeEvent) -> None:
        for listener in list(self._listeners):
            try:
                listener(event)
            except Exception:  # a listener's bug must not stop recording
                log.exception("episode listener failed on %s", event)
