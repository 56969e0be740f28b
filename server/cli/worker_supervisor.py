"""``blendagger up`` supervises its policy worker: started, checked, restarted, always ended.

- The worker runs ``blendagger worker`` in its own process group (``start_new_session``);
  :meth:`WorkerSupervisor.stop` sends the group SIGTERM, then SIGKILL after ``stop_grace_s``.
- Every exit path of ``up`` ends it: a normal return or an exception (``stop`` in ``finally``),
  SIGINT (KeyboardInterrupt), SIGTERM and SIGHUP (``server.cli.process_group.exit_on_signals``
  turns them into ``SystemExit`` so the clean-up runs), and the death of ``up`` itself, kill -9
  included: the child asks Linux for ``PR_SET_PDEATHSIG`` = SIGTERM between fork and exec
  (``server.cli.process_group``). Chosen over a watchdog pipe because it needs no code in the
  worker and no thread reading a pipe; the signal fires when the *thread* that started the child
  ends, so restarts are made by the supervisor's own thread, which lives until ``stop``. (Other
  platforms: no parent-death signal.)
- A crashed worker is restarted after 1, 2, 4 ... 30 s (:func:`restart_delay_s`; the count
  resets once a worker has run ``stable_after_s``); each restart is logged and counted
  (``restarts``). Its output goes to ``log_path``.
- A port held by any other process is an error naming the port and how to find the holder
  (:class:`WorkerPortInUse`), never a silent reuse. After a start the worker's ``/healthz`` must
  name the child's pid, and its metadata (over the websocket, with the key) the checkpoint's id.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import secrets
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from policy_worker.errors import PolicyClientError
from policy_worker.worker_config import read_served_checkpoint
from server.cli.process_group import die_with_parent, exit_reason, stop_process_group
from server.core.worker_auth import WORKER_API_KEY_ENV, WORKER_API_KEY_FILE

log = logging.getLogger("blendagger.worker")

WORKER_NICENESS: Final = 5  # see server.cli.commands.start_worker


class WorkerSupervisorError(Exception):
    """The policy worker could not be started (the message says why and what to do)."""


class WorkerPortInUse(WorkerSupervisorError):
    """The worker's port is held by a process this supervisor did not start."""


@dataclass(frozen=True)
class WorkerSupervisorConfig:
    """What the supervised worker serves and how it is watched."""

    checkpoint: Path
    """Checkpoint directory the worker serves (and is restarted with)."""
    port: int = 8765
    """TCP port of the worker (not 0: the supervisor must know it)."""
    host: str = "127.0.0.1"
    """Address the worker binds."""
    api_key: str | None = None
    """Key handed to the worker in its environment; ``None``: ``--allow-unauthenticated``."""
    checkpoint_roots: tuple[Path, ...] = ()
    """Folders the worker's ``load`` may read (default: the checkpoint's parent)."""
    log_path: Path = Path("var/worker.log")
    """File the worker's output is appended to."""
    served_checkpoint_file: Path | None = None
    """File the worker writes the checkpoint it serves to (start, every hot load): a restart after a
    crash serves that one, so a fine-tune hot-loaded before the crash is not silently undone."""
    niceness: int = WORKER_NICENESS
    """CPU niceness of the worker, 0-19."""
    start_timeout_s: float = 120.0
    """How long a start may take until the worker answers, in s."""
    stop_grace_s: float = 10.0
    """Time between SIGTERM and SIGKILL of the worker's group, in s."""
    backoff_initial_s: float = 1.0
    """Delay before the first restart after a crash, in s (doubles per crash)."""
    backoff_max_s: float = 30.0
    """Longest delay between restarts, in s."""
    stable_after_s: float = 60.0
    """A worker that ran this long resets the backoff, in s."""
    poll_interval_s: float = 0.2
    """How often the worker's process is checked, in s."""

    def __post_init__(self) -> None:
        if not 1 <= self.port <= 65535:
            raise ValueError(f"port must be in [1, 65535], got {self.port}")
        if not 0 <= self.niceness <= 19:
            raise ValueError(f"niceness must be in [0, 19], got {self.niceness}")
        timings = ("start_timeout_s", "stop_grace_s", "backoff_initial_s", "backoff_max_s", "poll_interval_s")
        if any(not getattr(self, name) > 0 for name in timings) or self.stable_after_s < 0:
            raise ValueError(f"{', '.join(timings)} must be positive and stable_after_s >= 0")
        if self.backoff_initial_s > self.backoff_max_s:
            raise ValueError("backoff_initial_s must be <= backoff_max_s")

    @classmethod
    def for_up(
        cls,
        checkpoint: Path,
        port: int,
        api_key: str,
        var_dir: Path,
        checkpoint_roots: tuple[Path, ...] = (),
    ) -> WorkerSupervisorConfig:
        """``up``'s worker may load what the lab may hand it: the lab's checkpoint roots
        (``ServerSettings.checkpoint_roots``; default ``var/checkpoints``, where fine-tunes land, and
        ``var/experiments``) and the served checkpoint's folder."""
        lab_roots = checkpoint_roots or (var_dir / "checkpoints", var_dir / "experiments")
        roots = dict.fromkeys([*(root.resolve() for root in lab_roots), checkpoint.resolve().parent])
        return cls(
            checkpoint,
            port,
            api_key=api_key,
            checkpoint_roots=tuple(roots),
            log_path=var_dir / "worker.log",
            served_checkpoint_file=var_dir / "worker_served_checkpoint",
        )

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"


def load_or_create_worker_api_key(var_dir: Path) -> str:
    """The key in ``<var_dir>/worker_api_key`` (0600), generated on first use and reused."""
    path = var_dir / WORKER_API_KEY_FILE
    if path.exists():
        path.chmod(0o600)
        key = path.read_text(encoding="utf-8").strip()
        if key:
            return key
        path.unlink()  # an empty file from an interrupted first write
    var_dir.mkdir(parents=True, exist_ok=True)
    key = secrets.token_urlsafe(32)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as out:
        out.write(key + "\n")
    return key


def restart_delay_s(failures: int, initial_s: float = 1.0, max_s: float = 30.0) -> float:
    """Delay before a restart after ``failures`` recent crashes: 1, 2, 4 ... capped at ``max_s``."""
    return float(min(max_s, initial_s * 2.0 ** min(failures, 32)))


def ensure_port_free(host: str, port: int) -> None:
    """``WorkerPortInUse`` if another process listens on ``host:port``."""
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    except socket.gaierror as exc:
        raise WorkerSupervisorError(f"cannot resolve the worker's host {host!r}: {exc}") from exc
    with socket.socket(family, kind, proto) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the worker binds
        try:
            probe.bind(address)
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE:
                raise WorkerSupervisorError(f"cannot bind {host}:{port} for the worker: {exc}") from exc
            raise WorkerPortInUse(
                f"port {port} on {host} is already in use by a process this blendagger up did not start "
                f"(an old worker, or another program); it is not reused. Find it with "
                f"`ss -ltnp 'sport = :{port}'` or `lsof -iTCP:{port} -sTCP:LISTEN`, stop it, or choose "
                "another port with --worker-port"
            ) from exc


def worker_command(config: WorkerSupervisorConfig, checkpoint: Path | None = None) -> list[str]:
    """``blendagger worker ...`` for this interpreter; the key is never on it (see ``spawn_worker``)."""
    served = checkpoint or config.checkpoint
    command = [sys.executable, "-m", "server.cli.main", "worker", "--checkpoint", str(served)]
    if config.served_checkpoint_file is not None:
        command += ["--served-checkpoint-file", str(config.served_checkpoint_file)]
    command += ["--host", config.host, "--port", str(config.port)]
    if config.checkpoint_roots:
        command += ["--checkpoint-roots", *(str(root) for root in config.checkpoint_roots)]
    if config.api_key is None:
        command.append("--allow-unauthenticated")
    return [*command, "--nice", str(config.niceness)]


def spawn_worker(config: WorkerSupervisorConfig, checkpoint: Path | None = None) -> subprocess.Popen[bytes]:
    """Start the worker in its own process group; the key goes in its environment."""
    config.log_path.parent.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if k != WORKER_API_KEY_ENV}
    if config.api_key is not None:
        env[WORKER_API_KEY_ENV] = config.api_key
    with config.log_path.open("ab") as logfile:  # the child keeps its own descriptor
        return subprocess.Popen(
            worker_command(config, checkpoint),
            stdin=subprocess.DEVNULL,
            stdout=logfile,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
            preexec_fn=die_with_parent(os.getpid()),  # noqa: PLW1509 - only prctl and getppid
        )


class WorkerSupervisor:
    """Starts the worker, checks it, restarts it when it dies, and ends its group on ``stop``."""

    def __init__(self, config: WorkerSupervisorConfig) -> None:
        self.config = config
        self.restarts = 0
        self._proc: subprocess.Popen[bytes] | None = None
        self._started_at = 0.0
        self._serving = config.checkpoint
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return self.config.url

    @property
    def pid(self) -> int | None:
        """The current worker's pid (``None`` before the first start)."""
        return None if self._proc is None else self._proc.pid

    def start(self) -> None:
        """Start and check the worker (``WorkerSupervisorError`` if it fails), then watch it."""
        self._launch()
        self._thread = threading.Thread(target=self._watch, name="worker-supervisor", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """End the worker's process group; no restart after this."""
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(timeout=self.config.stop_grace_s + 15.0)
        if self._proc is not None:
            stop_process_group(self._proc, self.config.stop_grace_s)

    def __enter__(self) -> WorkerSupervisor:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ internals

    def _launch(self, checkpoint: Path | None = None) -> None:
        self._started_at = time.monotonic()
        self._serving = checkpoint or self.config.checkpoint
        ensure_port_free(self.config.host, self.config.port)
        offset = self.config.log_path.stat().st_size if self.config.log_path.exists() else 0
        process = spawn_worker(self.config, self._serving)
        self._proc = process
        try:
            self._wait_ready(process, offset)
        except BaseException:
            stop_process_group(process, self.config.stop_grace_s)
            raise

    def _wait_ready(self, process: subprocess.Popen[bytes], log_offset: int) -> None:
        config = self.config
        deadline = time.monotonic() + config.start_timeout_s
        while True:
            if process.poll() is not None:
                raise WorkerSupervisorError(
                    f"the policy worker exited with code {process.returncode} while starting; "
                    f"its output ({config.log_path}):\n{_log_tail(config.log_path, log_offset)}"
                )
            if self._stopping.is_set():
                raise WorkerSupervisorError("stopped while the policy worker was starting")
            health = _health(config.host, config.port)
            if health is not None:
                break
            if time.monotonic() > deadline:
                raise WorkerSupervisorError(
                    f"the policy worker did not answer on {config.host}:{config.port} within "
                    f"{config.start_timeout_s:.0f} s; see {config.log_path}"
                )
            time.sleep(config.poll_interval_s)
        if health.get("pid") != process.pid:
            raise WorkerPortInUse(
                f"{config.host}:{config.port} is answered by pid {health.get('pid')!r}, not by the worker "
                f"this blendagger up started (pid {process.pid}); find the holder with "
                f"`ss -ltnp 'sport = :{config.port}'`"
            )
        self._check_metadata()
        log.info("policy worker pid %d ready at %s (%s)", process.pid, config.url, self._serving)

    def _check_metadata(self) -> None:
        from policy_worker.client import RemotePolicy  # websockets: imported when a worker starts

        expected = _checkpoint_id(self._serving)
        try:
            with RemotePolicy(self.config.url, api_key=self.config.api_key, connect_timeout_s=10.0) as client:
                served = client.spec.checkpoint_id
        except PolicyClientError as exc:
            raise WorkerSupervisorError(
                f"the policy worker started but refused its own client: {exc}"
            ) from exc
        if expected is not None and served != expected:
            raise WorkerSupervisorError(
                f"the policy worker serves checkpoint {served!r}; {self._serving} is {expected!r}"
            )

    @property
    def serving(self) -> Path:
        """The checkpoint the current worker was started with."""
        return self._serving

    def _last_served(self) -> Path:
        """What the crashed worker served last (its hot loads included), else what it started with."""
        if self.config.served_checkpoint_file is None:
            return self._serving
        served = read_served_checkpoint(self.config.served_checkpoint_file)
        if served is None or not (served / "config.json").exists():
            return self._serving
        return served

    def _watch(self) -> None:
        failures = 0
        while not self._stopping.wait(self.config.poll_interval_s):
            process = self._proc
            if process is None or process.poll() is None:
                continue
            try:
                ran_s = time.monotonic() - self._started_at
                failures = 0 if ran_s >= self.config.stable_after_s else failures
                delay = restart_delay_s(failures, self.config.backoff_initial_s, self.config.backoff_max_s)
                failures += 1
                self.restarts += 1
                log.warning(
                    "the policy worker (pid %d) %s after %.0f s; restart %d in %.1f s (output: %s)",
                    process.pid,
                    exit_reason(process.returncode),
                    ran_s,
                    self.restarts,
                    delay,
                    self.config.log_path,
                )
                stop_process_group(process, self.config.stop_grace_s)
                if self._stopping.wait(delay):
                    return
                self._launch(self._last_served())
                log.warning(
                    "the policy worker is back (pid %s, restart %d, serving %s)",
                    self.pid,
                    self.restarts,
                    self._serving,
                )
            except WorkerSupervisorError as exc:
                if self._stopping.is_set():
                    return  # stop() came during the restart: nothing failed
                log.error("restart %d of the policy worker failed: %s", self.restarts, exc)
            except Exception:  # the watcher must outlive anything one restart does
                log.exception("restart %d of the policy worker failed", self.restarts)


def _health(host: str, port: int) -> dict[str, Any] | None:
    try:
        with urllib.request.urlopen(f"http://{host}:{port}/healthz", timeout=1.0) as response:
            body = json.loads(response.read(4096))
    except (OSError, ValueError, urllib.error.URLError):
        return None
    return body if isinstance(body, dict) else {}


def _checkpoint_id(checkpoint: Path) -> str | None:
    try:
        value = json.loads((checkpoint / "config.json").read_text(encoding="utf-8")).get("checkpoint_id")
    except (OSError, ValueError, AttributeError):
        return None  # not a checkpoint: the worker says so when it fails to load it
    return None if value is None else str(value)


def _log_tail(path: Path, offset: int, lines: int = 20) -> str:
    try:
        with path.open("rb") as f:
            f.seek(offset)
            text = f.read().decode("utf-8", "replace")
    except OSError:
        return "(no output)"
    return "\n".join(text.splitlines()[-lines:]) or "(no output)"
