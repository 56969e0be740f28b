"""``up`` and ``serve`` refuse clashing or taken ports at once, before the first run's demos and
training (minutes) and before starting a worker."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from server.cli.main import main
from server.cli.ports import ports_problem


@pytest.fixture
def taken_port() -> Iterator[int]:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        yield int(other.getsockname()[1])


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def test_the_same_port_twice_and_a_taken_port_are_named(taken_port: int) -> None:
    free = _free_port()
    assert ports_problem("127.0.0.1", {"port": free, "worker_port": free}) == (
        f"port and worker_port are both {free}: give --port and --worker-port different ports"
    )
    problem = ports_problem("127.0.0.1", {"port": free, "scene_view_port": taken_port})
    assert problem is not None and f"scene_view_port {taken_port}" in problem and "in use" in problem
    assert f"ss -ltnp 'sport = :{taken_port}'" in problem and "--scene-view-port" in problem
    assert ports_problem("127.0.0.1", {"port": free, "scene_view_port": 0, "worker_port": 0}) is None
    # The 3D view moves to a free port by itself: taken is fine, the server's own port is not.
    movable = ("scene_view_port",)
    assert ports_problem("127.0.0.1", {"port": free, "scene_view_port": taken_port}, movable) is None
    assert ports_problem("127.0.0.1", {"port": free, "scene_view_port": free}, movable) is not None


def test_up_with_its_worker_on_the_servers_port_exits_2_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    port = _free_port()
    argv = ["up", "--port", str(port), "--worker-port", str(port), "--var-dir", str(tmp_path / "var")]
    assert main(argv) == 2
    assert f"port and worker_port are both {port}" in capsys.readouterr().err
    assert not (tmp_path / "var" / "demos").exists()  # no first-run demos were recorded


def test_up_and_serve_with_a_taken_port_exit_2(
    taken_port: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    var = str(tmp_path / "var")
    assert main(["up", "--port", str(taken_port), "--var-dir", var]) == 2
    assert "already in use" in capsys.readouterr().err
    assert main(["serve", "--policy", "scripted", "--port", str(taken_port), "--var-dir", var]) == 2
    assert f"port {taken_port}" in capsys.readouterr().err
