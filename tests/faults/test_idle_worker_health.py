"""A worker that dies while the station is idle (no episode, so no chunk requests) shows in the
broker's error, and so in /healthz, within a couple of heartbeats; it clears when the worker is
back. Before: /healthz said "ok" for as long as no episode ran against the dead worker."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from policy_worker.client import RemotePolicy
from policy_worker.worker import PolicyWorker, WorkerThread
from policy_worker.worker_config import WorkerConfig
from server.station.chunk_broker import ChunkBroker
from server.station.settings import BrokerConfig
from tests.faults.worker_fixtures import tiny_checkpoint

KEY = "idle-heartbeat-key-0123456789"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_checkpoint(tmp_path_factory.mktemp("tiny"))


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _wait_for(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def test_an_idle_broker_notices_a_dead_worker_and_its_return(checkpoint: Path) -> None:
    port = _free_port()
    config = WorkerConfig(checkpoint, port=port, api_key=KEY)
    policy = RemotePolicy(f"ws://127.0.0.1:{port}", api_key=KEY, timeout_s=1.0, connect_timeout_s=1.0)
    with WorkerThread(PolicyWorker(config)):
        broker = ChunkBroker(policy, BrokerConfig(heartbeat_s=0.2), period_s=1 / 30)
        broker.start()
        time.sleep(0.6)  # a few heartbeats against the live worker
        assert broker.connected, broker.last_error
    worker = WorkerThread(PolicyWorker(config))  # the same port, started again below
    try:
        _wait_for(lambda: not broker.connected, 5.0, "the idle broker to notice the dead worker")
        assert broker.last_error.startswith("heartbeat failed")
        with worker:
            _wait_for(lambda: broker.connected, 5.0, "the broker to see the worker back")
    finally:
        broker.close()
        policy.close()


def test_no_heartbeat_when_disabled(checkpoint: Path) -> None:
    port = _free_port()
    policy = RemotePolicy(f"ws://127.0.0.1:{port}", api_key=KEY, timeout_s=1.0, connect_timeout_s=1.0)
    with WorkerThread(PolicyWorker(WorkerConfig(checkpoint, port=port, api_key=KEY))):
        broker = ChunkBroker(policy, BrokerConfig(heartbeat_s=0.0), period_s=1 / 30)
    broker.start()  # the worker is gone and nothing asks: the broker cannot know
    try:
        time.sleep(0.6)
        assert broker.connected
    finally:
        broker.close()
        policy.close()
