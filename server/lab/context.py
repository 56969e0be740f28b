"""The lab side's composition: database, auth, job runner and worker loader, built once.

The app's lifespan (``server.lab.app``) calls :meth:`LabContext.open` and keeps the result on
``app.state.lab`` (and its ``auth`` on ``app.state.auth``); the REST routers read it from there.
No FastAPI here.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import threading
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Final, Protocol

from sqlalchemy import select

from server.core.episode_format import EpisodeFormatError
from server.core.episode_reader import read_episode
from server.core.episode_validation import MAX_REASON_CHARS
from server.lab.auth import AuthService, load_or_create_staff_token
from server.lab.db import (
    Database,
    EpisodeRow,
    EpisodeStatus,
    Job,
    JobStatus,
    LabError,
    Round,
    RoundStatus,
    default_database_url,
    utc_now,
)
from server.lab.env_secrets import SecretFileError, env_or_file
from server.lab.jobs import JobRunner
from server.lab.study import models as _study_models  # noqa: F401 - registers the study tables
from server.lab.worker_loader import WorkerCheckpointLoader

log = logging.getLogger(__name__)
DB_URL_ENV: Final = "BLENDAGGER_DB_URL"
JOB_PRIORITY_ENV: Final = "BLENDAGGER_JOB_PRIORITY"  # "idle" (SCHED_IDLE) or "nice"
DEFAULT_FINE_TUNE_TARGET: Final = "server.lab.round_jobs:fine_tune_policy"
DEFAULT_EVALUATE_TARGET: Final = "server.lab.round_jobs:evaluate_in_simulation"


class CheckpointLoader(Protocol):
    """Hot-loads a checkpoint into the policy worker; returns what the worker reports."""

    def load(self, checkpoint_path: str) -> str: ...


@dataclass(frozen=True)
class LabConfig:
    """Where the lab keeps its data and how it reaches the worker.

    ``fine_tune_target`` and ``evaluate_target`` are ``"module:function"`` names of the
    functions the jobs run in a subprocess (see ``server.lab.round_jobs``).
    """

    var_dir: Path = Path("var")
    db_url: str | None = None  # default: $BLENDAGGER_DB_URL, else sqlite:///<var_dir>/blendagger.db
    staff_token: str = ""  # default: $BLENDAGGER_STAFF_TOKEN, else <var_dir>/staff_token
    station_id: str = "station-1"
    worker_url: str | None = None  # ws://host:port of the policy worker, for hot-loading
    worker_api_key: str = ""
    worker_timeout_s: float = 30.0
    hot_load_wait_s: float = 900.0  # a fine-tune waits this long for a running episode to end
    fine_tune_target: str = DEFAULT_FINE_TUNE_TARGET
    evaluate_target: str = DEFAULT_EVALUATE_TARGET
    job_timeout_s: float = 6 * 3600.0
    job_idle_priority: bool = True  # SCHED_IDLE for job subprocesses (else nice 10), see server.lab.jobs
    max_concurrent_jobs: int = 1
    # Where checkpoints may be (server.lab.checkpoint_roots); () = var_dir/checkpoints (``up``'s
    # default policy, fine-tune outputs) and var_dir/experiments (``blendagger experiment --out``).
    checkpoint_roots: tuple[Path, ...] = ()

    def __post_init__(self) -> None:
        for name in ("fine_tune_target", "evaluate_target"):
            value = getattr(self, name)
            if value.count(":") != 1:
                raise ValueError(f"{name} must look like 'package.module:function', got {value!r}")
        if not (self.worker_timeout_s > 0 and self.job_timeout_s > 0):
            raise ValueError("worker_timeout_s and job_timeout_s must be positive")
        if self.max_concurrent_jobs < 1:
            raise ValueError("max_concurrent_jobs must be >= 1")
        if not all(isinstance(root, Path) for root in self.checkpoint_roots):
            raise ValueError("checkpoint_roots must be a tuple of pathlib.Path")

    @property
    def episodes_dir(self) -> Path:
        return self.var_dir / "episodes"

    @property
    def jobs_dir(self) -> Path:
        return self.var_dir / "jobs"

    @property
    def checkpoints_dir(self) -> Path:
        return self.var_dir / "checkpoints"

    @property
    def experiments_dir(self) -> Path:
        return self.var_dir / "experiments"

    @property
    def checkpoint_root_dirs(self) -> tuple[Path, ...]:
        """The checkpoint roots, absolute; relative checkpoint paths resolve against the first."""
        roots = self.checkpoint_roots or (self.checkpoints_dir, self.experiments_dir)
        return tuple(root.resolve() for root in roots)

    @property
    def evaluations_dir(self) -> Path:
        """Recorded evaluation rollouts (apart from the station's recordings)."""
        return self.var_dir / "evaluations"

    @property
    def exports_dir(self) -> Path:
        return self.var_dir / "exports"


class EpisodeIndexer:
    """Applies station episode events to the index on its own thread, so the recorder thread that
    emits them never waits on the database (its flushes are what make recording crash-safe)."""

    def __init__(self, db: Database) -> None:
        self._db = db
        self._events: queue.Queue[Any] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="episode-indexer", daemon=True)
        self._thread.start()

    def submit(self, event: Any) -> None:
        self._events.put(event)

    def drain(self, timeout_s: float = 10.0) -> bool:
        """Wait until every submitted event is applied (tests, shutdown); False on timeout."""
        done = threading.Event()
        self._events.put(done)
        return done.wait(timeout_s)

    def close(self) -> None:
        self.drain()
        self._events.put(None)
        self._thread.join(timeout=10.0)

    def _run(self) -> None:
        while True:
            event = self._events.get()
            if event is None:
                return
            if isinstance(event, threading.Event):
                event.set()
                continue
            try:
                record_episode_event(self._db, event)
            except Exception:  # keep indexing; the episode file itself is safe
                log.exception("could not index episode event %r", event)


@dataclass
class LabContext:
    config: LabConfig
    db: Database
    auth: AuthService
    jobs: JobRunner
    checkpoint_loader: CheckpointLoader | None
    indexer: EpisodeIndexer

    @classmethod
    def open(cls, config: LabConfig, *, checkpoint_loader: CheckpointLoader | None = None) -> LabContext:
        """Open the database (create tables), the auth service and the job runner."""
        priority = os.environ.get(JOB_PRIORITY_ENV, "").strip().lower()
        if priority:
            if priority not in ("idle", "nice"):
                raise LabError(f"{JOB_PRIORITY_ENV}={priority!r}; valid: idle, nice")
            config = replace(config, job_idle_priority=priority == "idle")
        config.var_dir.mkdir(parents=True, exist_ok=True)
        try:  # $BLENDAGGER_DB_URL, or the file $BLENDAGGER_DB_URL_FILE (a container secret)
            env_url = env_or_file(DB_URL_ENV)
        except SecretFileError as exc:
            raise LabError(str(exc)) from exc
        url = config.db_url or env_url or default_database_url(config.var_dir)
        db = Database(url)
        db.create_all()
        staff_token = config.staff_token or load_or_create_staff_token(config.var_dir)
        jobs = JobRunner(db, config.jobs_dir, max_workers=config.max_concurrent_jobs)
        jobs.recover()
        reconcile_running_episodes(db)
        reconcile_fine_tuning_rounds(db)
        if checkpoint_loader is None and config.worker_url:
            checkpoint_loader = WorkerCheckpointLoader(
                config.worker_url, api_key=config.worker_api_key, timeout_s=config.worker_timeout_s
            )
        return cls(config, db, AuthService(staff_token, db), jobs, checkpoint_loader, EpisodeIndexer(db))

    def on_episode_event(self, event: Any) -> None:
        """The station's episode listener: keeps the index in step (operator-started episodes,
        faults, crash recovery). ``server.lab.app`` registers it; see :func:`record_episode_event`.
        Returns at once: the event is applied on the indexer thread."""
        self.indexer.submit(event)

    def attach_station(self, station: Any) -> None:
        station.add_episode_listener(self.on_episode_event)

    def close(self) -> None:
        self.indexer.close()
        self.jobs.shutdown()
        self.db.dispose()


def record_episode_event(db: Database, event: Any) -> None:
    """Apply a station ``EpisodeEvent`` (kind "started", "stopped", "interrupted" or "failed").

    Runs on the indexer thread. Rows the REST API already closed keep their status, except that a
    "failed" event (the recorder failed the episode) marks any row but a discarded one failed,
    with the reason and the ticks the file really holds; an episode the index does not know
    (started by an operator, or recovered after a crash) is added.
    """
    kind = str(getattr(event, "kind", ""))
    episode_id = str(event.episode_id)
    path = str(event.path) if getattr(event, "path", None) is not None else None
    metadata = dict(getattr(event, "metadata", {}) or {})
    with db.transaction() as session:
        row = session.get(EpisodeRow, episode_id)
        if row is None:
            round_id = metadata.get("round_id")
            if not isinstance(round_id, int) or session.get(Round, round_id) is None:
                round_id = None
            row = EpisodeRow(
                id=episode_id, round_id=round_id, source=str(metadata.get("source", "collection"))
            )
            session.add(row)
        row.path = row.path or path
        if kind == "started":
            return
        if kind == "failed":
            row.n_ticks = int(getattr(event, "n_ticks", 0))  # what the file holds, not what was sent
            if row.status != EpisodeStatus.DISCARDED:
                row.status = EpisodeStatus.FAILED
                row.end_reason = str(getattr(event, "reason", "") or "recorder failed")[:MAX_REASON_CHARS]
            row.ended_at = row.ended_at or utc_now()
            return
        row.n_ticks = max(row.n_ticks, int(getattr(event, "n_ticks", 0)))
        if row.status == EpisodeStatus.RUNNING:
            reason = str(getattr(event, "reason", "")) or kind
            if reason == "discarded":
                row.status = EpisodeStatus.DISCARDED
            elif kind == "interrupted":
                row.status = EpisodeStatus.INTERRUPTED
            else:
                row.status = EpisodeStatus.COMPLETE
            row.end_reason = reason
            row.ended_at = utc_now()


def reconcile_running_episodes(db: Database) -> list[str]:
    """At startup, episodes the index still calls running were cut by a crash: mark them
    interrupted (their files, read up to the last flush, are kept). Returns their ids."""
    with db.transaction() as session:
        rows = session.scalars(select(EpisodeRow).where(EpisodeRow.status == EpisodeStatus.RUNNING)).all()
        for row in rows:
            row.status = EpisodeStatus.INTERRUPTED
            row.end_reason = "server restarted"
            row.ended_at = utc_now()
            if row.path is not None and Path(row.path).is_file():
                with contextlib.suppress(EpisodeFormatError):  # the station's recovery reports those
                    row.n_ticks = read_episode(Path(row.path)).n_ticks
        return [row.id for row in rows]


def reconcile_fine_tuning_rounds(db: Database) -> list[int]:
    """At startup, a round still "fine_tuning" whose job is no longer running failed with it
    (the server stopped mid-job): mark it failed so it can be trained again. Returns the ids."""
    with db.transaction() as session:
        rounds = session.scalars(select(Round).where(Round.status == RoundStatus.FINE_TUNING)).all()
        stale = []
        for round_ in rounds:
            job = session.get(Job, round_.fine_tune_job_id) if round_.fine_tune_job_id is not None else None
            if job is None or job.status in (JobStatus.FAILED, JobStatus.SUCCEEDED):
                round_.status = RoundStatus.FAILED
                stale.append(round_.id)
        return stale
