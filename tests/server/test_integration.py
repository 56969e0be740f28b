"""Integration: the MuJoCo adapter, the real policy worker process, the app and a scripted operator.

A tiny ``cpu-small`` checkpoint is trained (30 steps, ~10 s) from two scripted Lift demos that
are themselves recorded through the station's non-real-time loop, then served by
``blendagger worker`` in its own process.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("robosuite")
pytest.importorskip("torch")

from fastapi.testclient import TestClient

from robot_adapters.expert_registry import make_expert
from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_episode
from server.core.protocol import Ack, OperatorAction, OperatorCommand, OperatorInput, StateSnapshot, encode
from server.lab.app import create_app
from server.station.loop_types import TickObserver
from server.station.settings import BrokerConfig, LoopConfig, ServerSettings, StationConfig
from server.station.station import Station
from tests.server.test_app import recv_until
from tests.server.test_control_loop import recompute_alphas

STAFF = "integration-staff-token-0123456789"
pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _wait_port(port: int, timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.2)
    raise AssertionError(f"worker did not listen on {port}")


def _blendagger() -> list[str]:
    exe = shutil.which("blendagger")
    return [exe] if exe else [sys.executable, "-m", "server.cli.main"]


@dataclass
class Worker:
    checkpoint: Path
    port: int
    log: Path
    proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def start(self) -> None:
        with open(self.log, "ab") as log:
            self.proc = subprocess.Popen(
                [
                    *_blendagger(),
                    "worker",
                    "--checkpoint",
                    str(self.checkpoint),
                    "--port",
                    str(self.port),
                    "--infer-threads",
                    "1",
                    "--allow-unauthenticated",  # loopback only; the worker requires a key otherwise
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        _wait_port(self.port)

    def kill9(self) -> None:
        assert self.proc is not None
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=10)


@pytest.fixture(scope="module")
def worker(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Worker]:
    root = tmp_path_factory.mktemp("integration")
    adapter = MujocoAdapter(MujocoConfig(task="lift"))
    adapter.connect()
    config = StationConfig(
        loop=LoopConfig(realtime=False),
        broker=BrokerConfig(synchronous=True, replan_every=1),
        recorder_dir=root / "demos",
    )
    with Station(config, adapter, make_expert(adapter)) as station:
        for i in range(2):
            summary = station.run_episode(
                episode_id=f"demo-{i}",
                task="lift",
                seed=i,
                source=EpisodeSource.DEMO,
                metadata={},
                max_ticks=200,
            )
            assert summary.success
    result = subprocess.run(
        [
            *_blendagger(),
            "train",
            "--data-dirs",
            str(root / "demos"),
            "--output-dir",
            str(root / "ckpt"),
            "--preset",
            "cpu-small",
            "--num-steps",
            "30",
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    handle = Worker(root / "ckpt", _free_port(), root / "worker.log")
    handle.start()
    yield handle
    if handle.proc is not None and handle.proc.poll() is None:
        handle.proc.terminate()
        handle.proc.wait(timeout=10)


def test_operator_over_websocket_with_mujoco_and_worker(worker: Worker, tmp_path: Path) -> None:
    from policy_worker.client import RemotePolicy
    from policy_worker.config import preset
    from policy_worker.dataset import EpisodeDataset, load_episodes

    holder: list[Station] = []

    def factory(observer: TickObserver) -> Station:
        config = StationConfig(recorder_dir=tmp_path / "episodes")
        station = Station(
            config, MujocoAdapter(MujocoConfig(task="lift")), RemotePolicy(worker.url), observer=observer
        )
        holder.append(station)
        return station

    settings = ServerSettings(var_dir=tmp_path, staff_token=STAFF)
    with TestClient(create_app(settings, factory)) as client:
        token = client.app.state.auth.create_operator_session("station-1", ttl_s=600, label="bob").token  # type: ignore[attr-defined]
        with client.websocket_connect(f"/ws/operator?token={token}") as ws:
            ws.send_bytes(encode(OperatorCommand(OperatorAction.CLAIM)))
            recv_until(ws, Ack)
            ws.send_bytes(encode(OperatorCommand(OperatorAction.START_EPISODE)))
            recv_until(ws, Ack, timeout_s=20.0, pred=lambda m: "started" in m.detail)
            time.sleep(0.5)
            for seq in range(30):  # 1 s of pushing up and to the side at 30 Hz
                ws.send_bytes(encode(OperatorInput(seq=seq, twist=(0.0, 0.6, 0.7, 0.0, 0.0, 0.0))))
                time.sleep(1 / 30)
            seen = recv_until(ws, StateSnapshot, pred=lambda s: s.intervening[1] and s.alpha[1] < 0.5)
            assert seen.you_control and len(seen.planned_path) > 0
            recv_until(ws, StateSnapshot, pred=lambda s: s.deadman_tripped)
            time.sleep(0.3)
            ws.send_bytes(encode(OperatorCommand(OperatorAction.STOP_EPISODE)))
            recv_until(ws, Ack, timeout_s=10.0, pred=lambda m: "stopped" in m.detail)
        metrics = client.get("/metrics").text
        assert "blendagger_policy_latency_seconds_count" in metrics
    (path,) = sorted((tmp_path / "episodes").glob("*.episode"))
    episode = read_episode(path)
    cols = episode.columns
    assert episode.footer is not None and episode.footer.reason == "stopped"
    assert episode.header.task == "lift" and episode.header.metadata["operator"] == "bob"
    assert cols["human_present"].sum() >= 20 and cols["intervening"][:, 1].any()
    assert cols["policy_available"].mean() > 0.9
    np.testing.assert_allclose(cols["alpha"], recompute_alphas(cols, "blendagger"), atol=1e-9)
    # The worker's dataset reader takes the collected episode as training data.
    episodes = load_episodes([tmp_path / "episodes"])
    dataset = EpisodeDataset(episodes, preset("cpu-small").model)
    assert len(dataset) > 0 and dataset.n_ticks == episode.n_ticks


def test_worker_killed_mid_episode_robot_holds_and_recovers(worker: Worker, tmp_path: Path) -> None:
    from policy_worker.client import RemotePolicy

    config = StationConfig(
        recorder_dir=tmp_path / "episodes",
        broker=BrokerConfig(request_timeout_s=2.0, retry_backoff_s=0.1, max_backoff_s=0.5),
    )
    policy = RemotePolicy(worker.url, timeout_s=2.0, connect_timeout_s=1.0)
    with Station(config, MujocoAdapter(MujocoConfig(task="lift")), policy) as station:
        station.start_episode(
            episode_id="kill", task="lift", seed=3, source=EpisodeSource.COLLECTION, metadata={}
        )
        time.sleep(1.0)
        worker.kill9()
        killed_tick = station.snapshot().episode_tick
        time.sleep(1.0)
        held = station.snapshot()
        assert held.holding and "policy unavailable" in held.hold_reason
        dead_ticks = held.episode_tick - killed_tick
        worker.start()
        restarted_tick = station.snapshot().episode_tick
        deadline = time.monotonic() + 30.0
        while station.snapshot().holding and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not station.snapshot().holding, station.snapshot().hold_reason
        time.sleep(0.3)
        summary = station.stop_episode()
    cols = read_episode(summary.path).columns
    avail = cols["policy_available"]
    # The death is noticed at the next request (at most one replan period, 8 ticks, later);
    # from the failed request on, the robot holds every tick with zero motion commanded,
    # until the worker is back.
    first_hold = killed_tick + int(np.argmax(~avail[killed_tick:]))
    assert first_hold <= killed_tick + 8 + 2
    assert not avail[first_hold:restarted_tick].any()
    np.testing.assert_array_equal(cols["executed_action"][~avail, :6], 0.0)
    assert cols["holding"][~avail].all() and avail[-5:].all()
    assert summary.policy_unavailable_ticks >= restarted_tick - first_hold
    # The loop kept ticking while the worker was away (30 Hz; lenient on a loaded CI machine).
    assert dead_ticks >= 15
