"""The worker's process group, from the outside: parent-death signal, group stop, exit signals.

Linux only where it must be: ``PR_SET_PDEATHSIG`` (via libc's ``prctl``) makes a child get
SIGTERM when the *thread* that started it ends; elsewhere :func:`die_with_parent` only checks
that the parent is still there. See ``server.cli.worker_supervisor`` for why and how
``blendagger up`` uses these.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any, Final

log = logging.getLogger("blendagger.worker")

PR_SET_PDEATHSIG: Final = 1  # <linux/prctl.h>
_LIBC: Final = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


def die_with_parent(parent_pid: int) -> Callable[[], None]:
    """The child's ``preexec_fn``: SIGTERM when the starting thread ends; exit if it already has."""

    def preexec() -> None:
        if _LIBC is not None:
            _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent_pid:
            os._exit(1)

    return preexec


def stop_process_group(process: subprocess.Popen[bytes], grace_s: float) -> None:
    """SIGTERM the process's group, SIGKILL what is left after ``grace_s``, reap the leader."""
    try:
        if process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGTERM)
            try:
                process.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                log.warning(
                    "the policy worker (pid %d) ignored SIGTERM for %.0f s: SIGKILL", process.pid, grace_s
                )
    finally:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(process.pid, signal.SIGKILL)  # stragglers of the group, if any
        process.wait()


@contextlib.contextmanager
def exit_on_signals(signals: tuple[signal.Signals, ...] = (signal.SIGTERM, signal.SIGHUP)) -> Iterator[None]:
    """In the main thread, ``signals`` raise ``SystemExit(128 + signum)`` so clean-ups run.

    A second signal while cleaning up is ignored. uvicorn re-raises a SIGTERM it handled once it
    has shut down; with the default action that would kill the process before any ``finally``.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []

    def handler(signum: int, _frame: Any) -> None:
        if not fired:
            fired.append(signum)
            raise SystemExit(128 + signum)

    previous = {sig: signal.signal(sig, handler) for sig in signals}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def exit_reason(returncode: int) -> str:
    """How a process ended, for a log line: its exit code or the signal that killed it."""
    if returncode >= 0:
        return f"exited with code {returncode}"
    try:
        return f"was killed by {signal.Signals(-returncode).name}"
    except ValueError:
        return f"was killed by signal {-returncode}"
