"""Issue 13, item 5: ``blendagger up`` supervises its policy worker.

Before the fix the worker was a plain ``Popen`` in ``up``'s process group: it outlived ``up``
after SIGTERM (uvicorn re-raises the signal after its shutdown and the default action killed
``up`` before its ``finally``) and after kill -9; the next ``up`` could not bind the port, said
so only in ``var/worker.log`` and quietly used the old worker; nothing restarted a crashed
worker. Here a real ``blendagger up`` (fake adapter, a tiny checkpoint) is signalled and its
worker's process group must be gone; a foreign listener on the worker's port stops ``up`` with
a message naming the port; a real worker killed with SIGKILL under the supervisor comes back.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import stat
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from policy_worker.client import RemotePolicy
from server.cli.worker_supervisor import (
    WorkerPortInUse,
    WorkerSupervisor,
    WorkerSupervisorConfig,
    WorkerSupervisorError,
    ensure_port_free,
    load_or_create_worker_api_key,
    restart_delay_s,
)
from server.core.worker_auth import WORKER_API_KEY_FILE
from server.lab.worker_loader import WorkerCheckpointLoader
from tests.faults.worker_fixtures import copy_with_id, tiny_checkpoint

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="process groups, /proc and PR_SET_PDEATHSIG are Linux's"
)
KEY = "supervised-key-0123456789"
UP_READY = "blendagger is up"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_checkpoint(tmp_path_factory.mktemp("tiny"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stat(pid: int) -> list[str] | None:
    """Fields of ``/proc/<pid>/stat`` after the command name (state first); None if gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text(encoding="utf-8")
    except (FileNotFoundError, ProcessLookupError):
        return None
    return text.rsplit(")", 1)[1].split()


def _processes() -> Iterator[tuple[int, list[str]]]:
    """(pid, stat fields) of every live (not zombie) process."""
    for entry in Path("/proc").iterdir():
        fields = _stat(int(entry.name)) if entry.name.isdigit() else None
        if fields is not None and fields[0] != "Z":
            yield int(entry.name), fields


def _group(pgid: int) -> list[int]:
    """Live processes of process group ``pgid``."""
    return [pid for pid, fields in _processes() if int(fields[2]) == pgid]


def _children(pid: int) -> list[int]:
    return [child for child, fields in _processes() if int(fields[1]) == pid]


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    except FileNotFoundError:
        return []


def _wait_for(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s} s: {what}")
        time.sleep(0.1)


def _end_group(pgid: int) -> None:
    """Test clean-up: whatever is left of a group this test started."""
    if _group(pgid):
        os.killpg(pgid, signal.SIGKILL)


class Up:
    """A real ``blendagger up`` (fake adapter, given checkpoint) in its own session."""

    def __init__(self, root: Path, checkpoint: Path, worker_port: int) -> None:
        self.root = root
        self.var = root / "var"
        self.output = root / "up.log"
        self.command = [
            sys.executable, "-m", "server.cli.main", "up", "--adapter", "fake",
            "--checkpoint", str(checkpoint), "--worker-port", str(worker_port),
            "--port", str(_free_port()), "--var-dir", str(self.var),
            "--recorder-dir", str(self.var / "episodes"), "--no-scene-view",
        ]  # fmt: skip
        self.proc: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> Up:
        with self.output.open("wb") as out:
            self.proc = subprocess.Popen(
                self.command, cwd=self.root, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
            )
        return self

    def __exit__(self, *_exc: object) -> None:
        assert self.proc is not None
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)

    def text(self) -> str:
        return self.output.read_text(encoding="utf-8", errors="replace")

    def wait_ready(self) -> int:
        """Wait for the banner; the worker's pid."""
        proc = self.proc
        assert proc is not None
        _wait_for(lambda: UP_READY in self.text() or proc.poll() is not None, 180.0, "up ready")
        assert proc.poll() is None, self.text()[-3000:]
        (worker,) = [pid for pid in _children(proc.pid) if "worker" in _cmdline(pid)]
        return worker


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL], ids=lambda s: s.name)
def test_no_worker_outlives_up(checkpoint: Path, tmp_path: Path, sig: signal.Signals) -> None:
    with Up(tmp_path, checkpoint, _free_port()) as up:
        assert up.proc is not None
        worker = up.wait_ready()
        worker_group = os.getpgid(worker)
        try:
            assert worker_group != os.getpgid(up.proc.pid)  # its own process group
            key_file = up.var / WORKER_API_KEY_FILE
            assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
            key = key_file.read_text(encoding="utf-8").strip()
            assert key and not any(key in arg for arg in _cmdline(worker))  # not visible in ps
            os.kill(up.proc.pid, sig)
            up.proc.wait(timeout=60)
            _wait_for(lambda: not _group(worker_group), 20.0, f"the worker's group is gone after {sig.name}")
        finally:
            _end_group(worker_group)


def test_a_port_held_by_another_process_stops_up(checkpoint: Path, tmp_path: Path) -> None:
    with socket.socket() as foreign:
        foreign.bind(("127.0.0.1", 0))
        foreign.listen()
        port = foreign.getsockname()[1]
        with Up(tmp_path, checkpoint, port) as up:
            assert up.proc is not None
            try:
                code = up.proc.wait(timeout=90)
            except subprocess.TimeoutExpired:
                pytest.fail(
                    f"up kept running beside a foreign process on its worker port:\n{up.text()[-2000:]}"
                )
            assert code != 0 and UP_READY not in up.text()
            assert f"port {port}" in up.text() and "ss -ltnp" in up.text()


def test_a_killed_worker_is_restarted(
    checkpoint: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    config = WorkerSupervisorConfig(
        checkpoint, _free_port(), api_key=KEY, log_path=tmp_path / "worker.log", backoff_initial_s=0.2
    )
    caplog.set_level(logging.INFO, logger="blendagger.worker")
    supervisor = WorkerSupervisor(config)
    with supervisor:
        for restart in (1, 2):
            old = supervisor.pid
            assert old is not None
            os.kill(old, signal.SIGKILL)

            def back(restart: int = restart, old: int = old) -> bool:
                pid = supervisor.pid
                return supervisor.restarts == restart and pid != old and _health_pid(config) == pid

            _wait_for(back, 90.0, f"restart {restart}")
        with RemotePolicy(supervisor.url, api_key=KEY, timeout_s=60) as client:
            obs = {"robot0_eef_pos": np.zeros((2, 3)), "object-state": np.zeros((2, 3))}
            assert client.infer_stacked(obs).actions.shape == (16, 7)
        group = supervisor.pid
    assert group is not None and not _group(group)  # stopped: the whole group
    restarts = [r.getMessage() for r in caplog.records if "killed by SIGKILL" in r.getMessage()]
    assert len(restarts) == 2 and "restart 1 in 0.2 s" in restarts[0] and "restart 2 in 0.4 s" in restarts[1]


def test_a_restart_serves_the_checkpoint_hot_loaded_before_the_crash(
    checkpoint: Path, tmp_path: Path
) -> None:
    """Before: a restarted worker came back with the checkpoint ``up`` started with, silently
    undoing the fine-tune the lab had hot-loaded."""
    roots = tmp_path / "checkpoints"
    served = copy_with_id(checkpoint, roots / "base", "ckpt-base")
    fine_tuned = copy_with_id(checkpoint, roots / "round1", "ckpt-round1")
    config = WorkerSupervisorConfig(
        served,
        _free_port(),
        api_key=KEY,
        checkpoint_roots=(roots,),
        log_path=tmp_path / "worker.log",
        served_checkpoint_file=tmp_path / "served",
        backoff_initial_s=0.2,
    )
    supervisor = WorkerSupervisor(config)
    with supervisor:
        assert WorkerCheckpointLoader(supervisor.url, api_key=KEY).load(str(fine_tuned)) == "ckpt-round1"
        old = supervisor.pid
        assert old is not None
        os.kill(old, signal.SIGKILL)
        _wait_for(lambda: supervisor.restarts == 1 and _health_pid(config) == supervisor.pid, 90.0, "restart")
        assert supervisor.serving == fine_tuned.resolve()
        with RemotePolicy(supervisor.url, api_key=KEY, timeout_s=60) as client:
            assert client.spec.checkpoint_id == "ckpt-round1"


def _health_pid(config: WorkerSupervisorConfig) -> int | None:
    try:
        with urllib.request.urlopen(f"http://{config.host}:{config.port}/healthz", timeout=1.0) as r:
            return int(json.loads(r.read())["pid"])
    except OSError:
        return None


def test_a_worker_that_cannot_start_is_an_error_with_its_output(tmp_path: Path) -> None:
    config = WorkerSupervisorConfig(
        tmp_path / "missing", _free_port(), api_key=KEY, log_path=tmp_path / "w.log"
    )
    with pytest.raises(WorkerSupervisorError, match="exited with code") as info:
        WorkerSupervisor(config).start()
    assert "missing" in str(info.value)  # the worker's own words, from its log


def test_a_foreign_listener_is_named_with_how_to_find_it() -> None:
    with socket.socket() as foreign:
        foreign.bind(("127.0.0.1", 0))
        foreign.listen()
        port = foreign.getsockname()[1]
        with pytest.raises(WorkerPortInUse, match=f"port {port} .*ss -ltnp"):
            ensure_port_free("127.0.0.1", port)
    ensure_port_free("127.0.0.1", port)  # free again


def test_restart_delays_double_up_to_the_cap() -> None:
    assert [restart_delay_s(n) for n in range(8)] == [1, 2, 4, 8, 16, 30, 30, 30]
    assert restart_delay_s(1000, 0.5, 10.0) == 10.0


def test_the_key_file_is_private_and_reused(tmp_path: Path) -> None:
    key = load_or_create_worker_api_key(tmp_path)
    path = tmp_path / WORKER_API_KEY_FILE
    assert len(key) >= 40 and stat.S_IMODE(path.stat().st_mode) == 0o600
    path.chmod(0o644)
    assert load_or_create_worker_api_key(tmp_path) == key
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert load_or_create_worker_api_key(tmp_path / "other") != key


@pytest.fixture(autouse=True)
def _no_stray_children() -> Iterator[None]:
    yield
    leftovers = [pid for pid in _children(os.getpid()) if "worker" in _cmdline(pid)]
    assert not leftovers, f"workers left running: {leftovers}"
