"""Fault tests: kill -9 mid-episode and restart; a policy that dies and returns; adapter faults."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from robot_adapters.fake import FakeAdapter, FakeConfig
from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_episode
from server.station.recorder import Recorder
from server.station.settings import BrokerConfig, LoopConfig, StationConfig
from server.station.station import Station
from tests.server.fakes import ScriptedPolicy

ROOT = Path(__file__).resolve().parents[2]

_SERVER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from robot_adapters.fake import FakeAdapter
    from server.core.episode_format import EpisodeSource
    from server.station.settings import StationConfig
    from server.station.station import Station
    from tests.server.fakes import ScriptedPolicy

    directory = Path(sys.argv[1])
    station = Station(StationConfig(recorder_dir=directory), FakeAdapter(), ScriptedPolicy())
    station.start()
    src = EpisodeSource.COLLECTION
    station.start_episode(episode_id="old", task="reach", seed=1, source=src, metadata={})
    time.sleep(0.3)
    station.stop_episode()
    station.start_episode(episode_id="cut", task="reach", seed=2, source=src, metadata={})
    print(time.monotonic(), flush=True)
    time.sleep(60)
    """
)


def test_kill_9_mid_episode_then_restart_marks_interrupted(tmp_path: Path) -> None:
    directory = tmp_path / "episodes"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-c", _SERVER, str(directory)], stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT
    )
    try:
        assert proc.stdout is not None
        started_s = float(proc.stdout.readline())
        time.sleep(2.5)
        killed_s = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    old_bytes = (directory / "old.episode").read_bytes()
    cut = read_episode(directory / "cut.episode")
    assert cut.interrupted
    # Flushed at least every second: at most ~1 s (+ scheduling slack) of data is lost.
    last_s = float(cut.columns["t_monotonic_s"][-1])
    assert started_s < last_s and killed_s - last_s < 1.5
    assert cut.n_ticks <= (killed_s - started_s) * 30.0 + 5
    # Restart: recovery closes the cut episode and leaves the finished one byte for byte.
    recorder = Recorder(directory)
    recovered = recorder.start()
    recorder.close()
    assert recovered == [directory / "cut.episode"]
    after = read_episode(directory / "cut.episode")
    assert after.footer is not None and after.footer.reason == "interrupted"
    assert after.n_ticks == cut.n_ticks
    np.testing.assert_array_equal(after.columns["tick"], np.arange(cut.n_ticks))
    assert (directory / "old.episode").read_bytes() == old_bytes
    assert read_episode(directory / "old.episode").footer.reason == "stopped"  # type: ignore[union-attr]
    # A second restart finds nothing to do.
    assert Recorder(directory).start() == []


def test_torn_tail_is_cut_on_recovery(tmp_path: Path) -> None:
    directory = tmp_path / "episodes"
    config = StationConfig(
        loop=LoopConfig(realtime=False), broker=BrokerConfig(synchronous=True), recorder_dir=directory
    )
    station = Station(config, FakeAdapter(), ScriptedPolicy())
    station.start()
    station.start_episode(
        episode_id="torn", task="reach", seed=1, source=EpisodeSource.COLLECTION, metadata={}
    )
    for _ in range(20):
        station.loop.tick()
    station.recorder.sync()
    writer = station.recorder._writer
    assert writer is not None
    writer.flush()
    with open(directory / "torn.episode", "ab") as file:
        file.write(b"\x10\x00\x00\x00garbage")  # a half-written record, as after a crash
    recovered = Recorder(directory)
    assert recovered.start() == [directory / "torn.episode"]
    recovered.close()
    episode = read_episode(directory / "torn.episode")
    assert episode.footer is not None and episode.footer.reason == "interrupted" and episode.n_ticks == 20


def test_worker_dies_robot_holds_within_one_tick_and_recovers(tmp_path: Path) -> None:
    """Real-time loop, asynchronous broker: the policy goes down mid-episode and comes back."""
    adapter = FakeAdapter(FakeConfig())
    policy = ScriptedPolicy(latency_s=0.01, horizon=8, n_action_steps=8)  # no spare actions
    config = StationConfig(
        recorder_dir=tmp_path / "ep",
        broker=BrokerConfig(retry_backoff_s=0.05, max_backoff_s=0.1, margin_ticks=1),
    )
    with Station(config, adapter, policy) as station:
        station.start_episode(
            episode_id="w", task="reach", seed=1, source=EpisodeSource.COLLECTION, metadata={}
        )
        time.sleep(0.5)
        policy.down()
        time.sleep(0.6)
        assert station.snapshot().holding and "policy unavailable" in station.snapshot().hold_reason
        policy.up()
        time.sleep(0.6)
        assert not station.snapshot().holding
        summary = station.stop_episode()
    episode = read_episode(summary.path)
    cols = episode.columns
    avail = cols["policy_available"]
    first_hold = int(np.argmax(~avail))
    assert first_hold > 0 and not avail[first_hold:].all() and avail[-5:].all()
    # While held every executed motion command is zero; deadlines were kept throughout.
    np.testing.assert_array_equal(cols["executed_action"][~avail, :6], 0.0)
    assert cols["holding"][~avail].all()
    assert np.median(cols["lateness_s"]) < 0.005  # (p99 and max: see bench/server_loop.py)
    assert summary.policy_unavailable_ticks == int((~avail).sum())


def test_adapter_fault_ends_episode_and_holds(tmp_path: Path) -> None:
    adapter = FakeAdapter(FakeConfig(fault_on_call=10))
    config = StationConfig(
        loop=LoopConfig(realtime=False), broker=BrokerConfig(synchronous=True), recorder_dir=tmp_path / "ep"
    )
    with Station(config, adapter, ScriptedPolicy()) as station:
        station.start_episode(
            episode_id="f", task="reach", seed=1, source=EpisodeSource.COLLECTION, metadata={}
        )
        for _ in range(15):
            station.loop.tick()
        assert not station.episode_running
        assert "adapter fault" in station.snapshot().hold_reason
        station.start_episode(
            episode_id="f2", task="reach", seed=2, source=EpisodeSource.COLLECTION, metadata={}
        )
        station.loop.tick()
        assert station.snapshot().episode_state == "running" and not station.snapshot().holding
        station.sync_recorder()
    episode = read_episode(tmp_path / "ep" / "f.episode")
    assert episode.footer is not None and episode.footer.reason == "adapter_fault" and episode.n_ticks == 9
