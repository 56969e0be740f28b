"""Background jobs (fine-tuning, evaluation) that never touch the control loop.

:class:`JobRunner` runs job functions on its own worker threads, one job at a time by default,
and keeps each job's row in the database current (status, progress in [0, 1], message, result)
so ``GET /api/jobs/{id}`` can be polled. Heavy work (torch training, simulated rollouts) should
go through :func:`run_in_subprocess`: a spawned process at a lower CPU priority whose stdout and
stderr go to the job's log file and whose progress comes back over a queue, so the GIL of the
server process (and its 30 Hz loop) is never held by training code.

A job that raises is marked ``failed`` with the exception's message; a job still ``queued`` or
``running`` when the server starts (the previous process died) is marked failed by
:meth:`JobRunner.recover`.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import multiprocessing
import os
import queue
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from sqlalchemy import event, select
from sqlalchemy.orm import Session

from server.lab.db import Database, Job, JobKind, JobStatus, LabError, fetch, utc_now

_POLL_S = 0.2


class JobFailed(LabError):
    """Raised inside a job to fail it with a clear message (no traceback in the message)."""


class ProgressReporter(Protocol):
    def __call__(self, progress: float, message: str = "") -> None: ...


class JobContext:
    """What a running job function gets: its id, its log file and a progress reporter."""

    def __init__(self, db: Database, job_id: int, log_path: Path, stop_requested: threading.Event) -> None:
        self._db = db
        self.job_id = job_id
        self.log_path = log_path
        self.stop_requested = stop_requested  # set when the server shuts down: end early
        self._lock = threading.Lock()

    def report(self, progress: float, message: str = "") -> None:
        """Record progress (clamped to [0, 1]; non-finite values are ignored) and a message."""
        with self._db.transaction() as session:
            job = fetch(session, Job, self.job_id, "job")
            if math.isfinite(progress):
                job.progress = min(1.0, max(0.0, float(progress)))
            if message:
                job.message = message[:2000]
        if message:
            self.log(message)

    def log(self, line: str) -> None:
        with self._lock, open(self.log_path, "a", encoding="utf-8") as file:
            file.write(line.rstrip("\n") + "\n")


JobFunction = Callable[[JobContext], dict[str, Any]]
SuccessHook = Callable[[Session, Job, dict[str, Any]], None]
FailureHook = Callable[[Session, Job, str], None]


@dataclass(frozen=True)
class _Hooks:
    on_success: SuccessHook | None
    on_failure: FailureHook | None


class JobRunner:
    """Runs job functions on worker threads and records their state in the database."""

    def __init__(self, db: Database, log_dir: Path, *, max_workers: int = 1) -> None:
        if max_workers < 1:
            raise ValueError("max_workers must be >= 1")
        self._db = db
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self._executor = ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix="lab-job")
        self._futures: dict[int, Future[None]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()

    def recover(self) -> list[int]:
        """Mark jobs left queued or running by a previous process as failed; return their ids."""
        with self._db.transaction() as session:
            stale = session.scalars(
                select(Job).where(Job.status.in_([JobStatus.QUEUED, JobStatus.RUNNING]))
            ).all()
            for job in stale:
                job.status = JobStatus.FAILED
                job.message = "the server stopped while this job was queued or running; start it again"
                job.ended_at = utc_now()
            return [job.id for job in stale]

    def submit(
        self,
        kind: JobKind,
        function: JobFunction,
        *,
        params: dict[str, Any] | None = None,
        round_id: int | None = None,
        checkpoint_id: int | None = None,
        on_success: SuccessHook | None = None,
        on_failure: FailureHook | None = None,
        session: Session | None = None,
    ) -> int:
        """Queue ``function``; return the new job's id. Hooks run in the job's final transaction.

        With ``session``, the job row is added to that (caller-committed) transaction and the
        function starts only after the caller commits; otherwise the row is committed here.
        """
        job = Job(kind=kind, params=params or {}, round_id=round_id, checkpoint_id=checkpoint_id)
        if session is None:
            with self._db.transaction() as own:
                self._add(own, job)
            self._start(job.id, function, _Hooks(on_success, on_failure), None)
        else:
            self._add(session, job)
            self._start(job.id, function, _Hooks(on_success, on_failure), session)
        return job.id

    def wait(self, job_id: int, timeout_s: float | None = None) -> JobStatus:
        """Block until the job ends (for tests and the CLI); return its final status."""
        with self._lock:
            future = self._futures.get(job_id)
        if future is not None:
            future.result(timeout=timeout_s)
        with self._db.session() as session:
            return fetch(session, Job, job_id, "job").status

    def shutdown(self) -> None:
        """Stop: running subprocess jobs are terminated and, like queued ones, marked failed."""
        self._stop.set()
        self._executor.shutdown(wait=True, cancel_futures=True)
        self.recover()

    def _add(self, session: Session, job: Job) -> None:
        session.add(job)
        session.flush()
        job.log_path = str(self.log_dir / f"job-{job.id}.log")

    def _start(self, job_id: int, function: JobFunction, hooks: _Hooks, session: Session | None) -> None:
        def submit(*_args: object) -> None:
            with self._lock:
                self._futures[job_id] = self._executor.submit(self._run, job_id, function, hooks)

        if session is None:
            submit()
        else:
            # Run only once the caller's transaction is durable; after a rollback, never.
            event.listen(session, "after_commit", submit, once=True)

    def _run(self, job_id: int, function: JobFunction, hooks: _Hooks) -> None:
        with self._db.transaction() as session:
            job = session.get(Job, job_id)
            if job is None:  # the caller's transaction rolled back
                return
            job.status = JobStatus.RUNNING
            job.started_at = utc_now()
            log_path = Path(job.log_path)
        context = JobContext(self._db, job_id, log_path, self._stop)
        try:
            result = function(context)
        except Exception as exc:
            context.log(traceback.format_exc())
            self._finish_failed(job_id, _failure_message(exc), hooks)
            return
        try:
            with self._db.transaction() as session:
                job = fetch(session, Job, job_id, "job")
                if hooks.on_success is not None:
                    hooks.on_success(session, job, result)
                job.status = JobStatus.SUCCEEDED
                job.progress = 1.0
                job.result = result
                job.ended_at = utc_now()
        except Exception as exc:
            context.log(traceback.format_exc())
            self._finish_failed(job_id, f"recording the result failed: {_failure_message(exc)}", hooks)

    def _finish_failed(self, job_id: int, message: str, hooks: _Hooks) -> None:
        with self._db.transaction() as session:
            job = fetch(session, Job, job_id, "job")
            job.status = JobStatus.FAILED
            job.message = message[:2000]
            job.ended_at = utc_now()
            if hooks.on_failure is not None:
                hooks.on_failure(session, job, message)


def _failure_message(exc: BaseException) -> str:
    if isinstance(exc, JobFailed):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


# ----------------------------------------------------------------------------- subprocesses

_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def resolve_target(name: str) -> Callable[..., Any]:
    """Import a ``"package.module:function"`` name; the error says what was not found."""
    module_name, _, attribute = name.partition(":")
    try:
        function = getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError, ValueError) as exc:
        raise LabError(f"cannot import job function {name!r}: {exc}") from exc
    if not callable(function):
        raise LabError(f"{name!r} is not callable")
    return function  # type: ignore[no-any-return]


def run_in_subprocess(
    context: JobContext,
    target: str,
    kwargs: dict[str, Any],
    *,
    timeout_s: float | None = None,
    niceness: int = 10,
    cpu_threads: int = 1,
    idle_priority: bool = False,
) -> dict[str, Any]:
    """Run ``target(report, **kwargs)`` in a spawned process; return its result dict.

    ``target`` names a module-level function (``"package.module:function"``); it is imported in
    the child only after the child has lowered its priority by ``niceness`` (or, with
    ``idle_priority``, moved to Linux's ``SCHED_IDLE``: CPU time only when nothing else wants it)
    and capped BLAS and OpenMP thread pools at ``cpu_threads``, so training yields to the loop.
    Its ``report(progress, message)`` calls update the job; its stdout and stderr go to the
    job's log. An exception in the child fails the job with the exception's type and message; a
    child that dies without a result (killed, segfault) fails it with the exit code.
    """
    spawn = multiprocessing.get_context("spawn")
    channel: multiprocessing.Queue[tuple[str, Any]] = spawn.Queue()
    process = spawn.Process(
        target=_child_main,
        args=(channel, target, kwargs, str(context.log_path), niceness, cpu_threads, idle_priority),
        name=f"lab-job-{context.job_id}",
        daemon=True,
    )
    process.start()
    deadline_s = None if timeout_s is None else time.monotonic() + timeout_s
    try:
        while True:
            message = _next_message(channel)
            if message is None:
                if not process.is_alive():
                    message = _next_message(channel)  # a last message may have raced the exit
                    if message is None or message[0] == "progress":
                        raise JobFailed(
                            f"the job process exited with code {process.exitcode} without a result"
                        )
                elif context.stop_requested.is_set():
                    raise JobFailed("the server stopped during this job; start it again")
                elif deadline_s is not None and time.monotonic() > deadline_s:
                    raise JobFailed(f"the job did not finish within {timeout_s:.0f} s")
                else:
                    continue
            kind, payload = message
            if kind == "progress":
                progress, text = payload
                context.report(progress, text)
                continue
            return _child_outcome(kind, payload)
    finally:
        if process.is_alive():
            process.terminate()
        process.join(timeout=5.0)


def _next_message(channel: multiprocessing.Queue[tuple[str, Any]]) -> tuple[str, Any] | None:
    try:
        return channel.get(timeout=_POLL_S)
    except queue.Empty:
        return None


def _child_outcome(kind: str, payload: Any) -> dict[str, Any]:
    if kind == "result":
        if not isinstance(payload, dict):
            raise JobFailed(f"the job returned {type(payload).__name__}, expected a dict")
        return payload
    raise JobFailed(str(payload))


def _child_main(
    channel: multiprocessing.Queue[tuple[str, Any]],
    target: str,
    kwargs: dict[str, Any],
    log_path: str,
    niceness: int,
    cpu_threads: int,
    idle_priority: bool,
) -> None:
    with contextlib.suppress(OSError):
        os.nice(niceness)
    if idle_priority and hasattr(os, "SCHED_IDLE"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    for name in _THREAD_ENV:  # read by numpy / torch when they are first imported, below
        os.environ[name] = str(cpu_threads)
    log_fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(log_fd, 1)
    os.dup2(log_fd, 2)

    def report(progress: float, message: str = "") -> None:
        channel.put(("progress", (float(progress), str(message))))

    try:
        result = resolve_target(target)(report, **kwargs)
        if not isinstance(result, dict):
            raise JobFailed(f"{target} returned {type(result).__name__}, expected a dict")
    except Exception as exc:
        traceback.print_exc()
        channel.put(("error", _failure_message(exc)))
    else:
        channel.put(("result", result))
    finally:
        channel.close()
        channel.join_thread()
