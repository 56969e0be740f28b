"""The chunk broker's latency compensation at a measured round trip, through a real worker.

A ``cpu-visual`` checkpoint is served by ``PolicyWorker`` (API key required) and reached by
``RemotePolicy``; a wrapper adds 150 ms to every round trip, as a far network would. The broker
runs in real time on a 30 Hz loop. Each executed action must be the chunk's step for the tick
it is executed at (``actions[t - b]`` of the chunk requested at tick ``b``), so the steps that
elapsed during the round trip are skipped, never replayed late.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from policy_worker.client import RemotePolicy
from policy_worker.worker import PolicyWorker, WorkerThread
from policy_worker.worker_config import WorkerConfig
from server.core.episode_reader import iter_episodes
from server.core.policy import ActionChunk, Observation, Policy, PolicySpec
from server.station.chunk_broker import ChunkBroker
from server.station.settings import BrokerConfig

pytestmark = pytest.mark.slow  # needs the rendered demonstrations (tests/policy_worker/visual.py)

EXTRA_LATENCY_S = 0.150
PERIOD_S = 1.0 / 30.0
TICKS = 75
API_KEY = "latency-test-key-0123456789"


class DelayedPolicy(Policy):
    """``policy`` with ``delay_s`` added to every ``infer``; records each chunk by request tick."""

    def __init__(self, policy: Policy, delay_s: float, tick_of: dict[int, int]) -> None:
        self.policy, self.delay_s, self.tick_of = policy, delay_s, tick_of
        self.chunks: dict[int, npt.NDArray[np.float64]] = {}  # request tick -> (T_p, A)
        self.replied_at_s: dict[int, float] = {}  # request tick -> monotonic time of the reply
        self.round_trips_s: list[float] = []
        self._lock = threading.Lock()

    @property
    def spec(self) -> PolicySpec:
        return self.policy.spec

    def infer(self, history: list[Observation]) -> ActionChunk:
        started = time.monotonic()
        time.sleep(self.delay_s)
        chunk = self.policy.infer(history)
        with self._lock:
            tick = self.tick_of[id(history[-1])]
            self.chunks[tick] = np.asarray(chunk.actions, dtype=np.float64)
            self.replied_at_s[tick] = time.monotonic()
            self.round_trips_s.append(time.monotonic() - started)
        return chunk

    def confidence(self, observation: Observation) -> float:
        return self.policy.confidence(observation)

    def reset(self) -> None:
        self.policy.reset()

    def close(self) -> None:
        self.policy.close()


@pytest.fixture(scope="module")
def remote_worker(visual_checkpoint: Path) -> Iterator[WorkerThread]:
    config = WorkerConfig(visual_checkpoint, port=0, api_key=API_KEY, infer_threads=1)
    with WorkerThread(PolicyWorker(config)) as running:
        yield running


def _camera_stream(demo_dir: Path, keys: list[str]) -> list[dict[str, Any]]:
    episode = next(iter_episodes(demo_dir))
    return [{k: np.asarray(episode.observation[k][t]) for k in keys} for t in range(episode.n_ticks)]


def test_executed_actions_are_the_chunk_steps_of_their_tick(
    remote_worker: WorkerThread, visual_demo_dir: Path
) -> None:
    tick_of: dict[int, int] = {}
    remote = RemotePolicy(remote_worker.url, api_key=API_KEY, timeout_s=5.0)
    delayed = DelayedPolicy(remote, EXTRA_LATENCY_S, tick_of)
    stream = _camera_stream(visual_demo_dir, list(remote.spec.observation_shapes))
    broker = ChunkBroker(delayed, BrokerConfig(request_timeout_s=3.0), PERIOD_S)
    kept: list[dict[str, Any]] = []  # every observation stays alive, so no id() is reused

    def observation(tick: int) -> dict[str, Any]:
        obs = dict(stream[tick % len(stream)])
        kept.append(obs)
        tick_of[id(obs)] = tick
        return obs

    broker.start()
    try:
        assert broker.prime(0, observation(0))
        executed: list[tuple[int, npt.NDArray[np.float64] | None]] = []
        started_at_s: dict[int, float] = {}
        t0 = time.monotonic()
        for tick in range(1, TICKS):
            time.sleep(max(0.0, t0 + tick * PERIOD_S - time.monotonic()))
            started_at_s[tick] = time.monotonic()
            step = broker.step(tick, observation(tick))
            executed.append((tick, step.action))
    finally:
        broker.close()

    assert min(delayed.round_trips_s) >= EXTRA_LATENCY_S
    assert broker.latency_s >= EXTRA_LATENCY_S  # what the broker measured and sizes its lead on
    assert len(delayed.chunks) >= TICKS // 8 - 1  # it replanned every T_a ticks throughout
    first_use: dict[int, int] = {}  # request tick -> first tick its chunk was executed
    horizon = remote.spec.horizon
    # One request is in flight at a time, so a chunk (usable from b + RTT to b + T_p - 1) is
    # followed in time only while two round trips fit in the horizon; a slower reply (a loaded
    # 2-core CI machine) may hold a tick, never execute a stale step.
    covered_s = (horizon / 2 - 1) * PERIOD_S  # two round trips, each up to a tick late
    for tick, action in executed:
        if action is None:
            assert max(delayed.round_trips_s) > covered_s, (tick, delayed.round_trips_s)
            continue
        matches = [
            base
            for base, actions in delayed.chunks.items()
            if 0 <= tick - base < horizon and np.array_equal(actions[tick - base], action)
        ]
        assert len(matches) == 1, (tick, matches)  # exactly the step t - b of one chunk
        first_use.setdefault(matches[0], tick)
    switched = [base for base in first_use if base > 0]
    assert len(switched) >= 5
    # How many ticks hold depends on the machine's speed (a benchmark's business); that a held
    # tick had nothing to execute does not. A reply is handed to the loop by the broker's thread
    # after ``replied_at_s``, so only chunks that arrived two ticks before count as available.
    for tick, action in executed:
        if action is None:
            available = [
                base
                for base, replied in delayed.replied_at_s.items()
                if replied < started_at_s[tick] - 2 * PERIOD_S and 0 <= tick - base < horizon
            ]
            assert not available, (tick, available)  # a chunk covered it: it should have run
    for base in switched:
        replied = delayed.replied_at_s[base]
        elapsed = sum(1 for t, at in started_at_s.items() if t > base and at < replied)
        assert elapsed >= math.floor(EXTRA_LATENCY_S / PERIOD_S) - 1  # the round trip took ticks...
        assert first_use[base] - base > elapsed  # ...and those steps of the chunk were skipped
