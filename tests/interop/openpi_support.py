"""Fixtures of the openpi tests: FakeAdapter demos, a tiny policy trained on them, a keyed worker.

The demos are recorded by the station itself (non-real-time, the fake task's scripted expert
in ``autonomous`` mode), so the checkpoint reads exactly the FakeAdapter's observation keys and
an ``OpenPiPolicy`` can drive a FakeAdapter station from it.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from robot_adapters.fake import FakeAdapter, FakeConfig
from robot_adapters.reference_policies import FakeReachExpert
from server.core.episode_format import EpisodeSource
from server.core.policy import Policy
from server.station.settings import BrokerConfig, LoopConfig, StationConfig
from server.station.station import Station

KEY = "openpi-interop-key-0123456789"
DEMO_TICKS = 60


def station_config(recorder_dir: Path, mode: str = "autonomous") -> StationConfig:
    """Non-real-time, synchronous broker: a run is a pure function of its seed."""
    return StationConfig(
        mode=mode,
        recorder_dir=recorder_dir,
        loop=LoopConfig(realtime=False),
        broker=BrokerConfig(synchronous=True),
    )


def record_fake_demos(directory: Path, n: int) -> Path:
    adapter = FakeAdapter(FakeConfig())
    with Station(station_config(directory), adapter, FakeReachExpert(adapter)) as station:
        for i in range(n):
            station.run_episode(
                episode_id=f"demo-{i:02d}",
                task="reach",
                seed=100 + i,
                source=EpisodeSource.DEMO,
                metadata={},
                max_ticks=DEMO_TICKS,
                stop_on_success=False,
            )
    return directory


def run_station(policy: Policy, directory: Path, seed: int, ticks: int) -> tuple[Path, str]:
    """One autonomous episode of ``policy`` on a FakeAdapter station: its file and the last
    snapshot's ``policy_warning``."""
    with Station(station_config(directory), FakeAdapter(FakeConfig()), policy) as station:
        summary = station.run_episode(
            episode_id=f"openpi-{seed}",
            task="reach",
            seed=seed,
            source=EpisodeSource.COLLECTION,
            metadata={},
            max_ticks=ticks,
            stop_on_success=False,
        )
        warning = station.snapshot().policy_warning
    assert summary.path is not None
    return summary.path, warning


@dataclass(frozen=True)
class Trained:
    demos: Path
    checkpoint: Path


@pytest.fixture(scope="session")
def fake_trained(tmp_path_factory: pytest.TempPathFactory) -> Trained:
    """A ``cpu-small`` policy trained for a few steps on 4 FakeAdapter demos."""
    import torch

    from policy_worker.training import base_config, train_policy

    root = tmp_path_factory.mktemp("openpi-fake")
    demos = record_fake_demos(root / "demos", 4)
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        config = base_config(
            "cpu-small", (demos,), root / "ckpt", num_steps=20, seed=1, progress=False, torch_threads=1
        )
        checkpoint = train_policy(config)
    finally:
        torch.set_num_threads(before)
    return Trained(demos, checkpoint)


@pytest.fixture(scope="session")
def keyed_worker(fake_trained: Trained) -> Iterator[str]:
    """The URL of a worker that requires ``KEY``, serving ``fake_trained``."""
    from policy_worker.worker import PolicyWorker, WorkerThread
    from policy_worker.worker_config import WorkerConfig

    config = WorkerConfig(fake_trained.checkpoint, port=0, api_key=KEY)
    with WorkerThread(PolicyWorker(config, environ={})) as running:
        yield running.url
