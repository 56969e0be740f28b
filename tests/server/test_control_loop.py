"""The control loop driven deterministically: fake adapter, scripted policy, non-real-time ticks."""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from robot_adapters.fake import FakeAdapter, FakeConfig
from server.core.arbitration import ArbitrationState, arbitrate, mode_from_name
from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_episode
from server.core.protocol import OperatorInput
from server.station.operator_session import ClientInfo, InputOutcome
from server.station.recorder import EpisodeEvent
from server.station.settings import BrokerConfig, LoopConfig, StationConfig
from server.station.station import Station, StationError
from tests.server.fakes import ScriptedPolicy


def fast_config(tmp_path: Path, **kwargs: object) -> StationConfig:
    return StationConfig(
        loop=LoopConfig(realtime=False),
        broker=BrokerConfig(synchronous=True),
        recorder_dir=tmp_path / "episodes",
        **kwargs,  # type: ignore[arg-type]
    )


def start(station: Station, episode_id: str = "ep-1", seed: int | None = 3) -> None:
    station.start_episode(
        episode_id=episode_id, task="reach", seed=seed, source=EpisodeSource.COLLECTION, metadata={"k": 1}
    )


def recompute_alphas(columns: dict[str, npt.NDArray[Any]], mode_name: str) -> npt.NDArray[np.float64]:
    """Re-run the arbitration over the recorded inputs; holding ticks freeze the state."""
    station_config = StationConfig()
    config = station_config.arbitration
    mode = mode_from_name(mode_name)
    state = ArbitrationState.initial(config.groups)
    out = []
    for t in range(columns["tick"].shape[0]):
        if not columns["policy_available"][t]:
            out.append(state.alpha)
            continue
        human = columns["human_action"][t] if columns["human_present"][t] else None
        result = arbitrate(
            human, columns["policy_action"][t], float(columns["confidence"][t]), state, mode, config
        )
        state = result.state
        out.append(result.alpha)
    return np.asarray(out)


def test_deterministic_episode_recorded_and_reproducible(tmp_path: Path) -> None:
    runs = []
    for i in range(2):
        adapter = FakeAdapter(FakeConfig())
        policy = ScriptedPolicy(toward_goal=True)
        with Station(fast_config(tmp_path / str(i)), adapter, policy) as station:
            summary = station.run_episode(
                episode_id="ep",
                task="reach",
                seed=7,
                source=EpisodeSource.EVALUATION,
                metadata={},
                max_ticks=60,
                stop_on_success=False,
            )
            assert station.sync_recorder()
        episode = read_episode(summary.path)
        runs.append(episode)
        assert summary.n_ticks == 60 == episode.n_ticks
        assert episode.footer is not None and episode.footer.reason == "timeout"
        assert episode.columns["policy_available"].all()
        # The executed command is what the adapter sent, tick by tick.
        sent = np.asarray([s.action for s in adapter.sent])
        np.testing.assert_allclose(episode.columns["executed_action"], sent)
        # Replanning every 8 executed actions: 60 ticks need ceil(60 / 8) chunks.
        assert policy.n_infer == 8
    np.testing.assert_array_equal(runs[0].columns["executed_action"], runs[1].columns["executed_action"])
    np.testing.assert_array_equal(
        runs[0].observation["robot0_eef_pos"], runs[1].observation["robot0_eef_pos"]
    )


def test_operator_input_blends_and_alphas_follow_arbitration(tmp_path: Path) -> None:
    adapter = FakeAdapter(FakeConfig())
    policy = ScriptedPolicy(direction=(0.5, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0))
    clock = [100.0]
    with Station(fast_config(tmp_path), adapter, policy, clock=lambda: clock[0]) as station:
        station.sessions.connect(ClientInfo("c1", "alice", "operator"))
        assert station.sessions.claim("c1")
        start(station)
        for t in range(40):
            if 10 <= t < 25:  # the operator pushes along -y, disagreeing with the policy
                value = OperatorInput(seq=t, twist=(0.0, -0.8, 0.0, 0.0, 0.0, 0.0))
                assert station.submit_operator_input("c1", value) is InputOutcome.ACCEPTED
            elif t == 25:
                station.sessions.release("c1")
            station.loop.tick()
            clock[0] += 1 / 30
        summary = station.stop_episode()
        station.sync_recorder()
    episode = read_episode(summary.path)
    cols = episode.columns
    assert cols["human_present"][10:25].all() and not cols["human_present"][:10].any()
    assert cols["intervening"][10:25, 0].all()
    # alpha on xy drops while the operator disagrees and recovers afterwards
    assert cols["alpha"][24, 0] < 0.1
    assert cols["alpha"][39, 0] > 0.95
    np.testing.assert_allclose(cols["alpha"], recompute_alphas(cols, "blendagger"), atol=1e-12)
    assert episode.header.mode == "blendagger" and episode.header.metadata["k"] == 1


def test_policy_failure_holds_and_is_flagged(tmp_path: Path) -> None:
    adapter = FakeAdapter(FakeConfig())
    policy = ScriptedPolicy()
    config = replace(
        fast_config(tmp_path), broker=BrokerConfig(synchronous=True, retry_backoff_s=1e-6, max_backoff_s=1e-6)
    )
    with Station(config, adapter, policy) as station:
        start(station)
        for _ in range(10):
            station.loop.tick()
        policy.down()
        n_sent = len(adapter.sent)
        holds = adapter.n_holds
        for _ in range(20):
            station.loop.tick()
        assert station.snapshot().holding
        assert "policy unavailable" in station.snapshot().hold_reason
        # The chunk fetched at tick 8 runs to the replan at tick 16, whose failure holds at once.
        assert len(adapter.sent) - n_sent == 16 - 10
        assert adapter.n_holds > holds
        policy.up()
        for _ in range(10):
            station.loop.tick()
        assert not station.snapshot().holding
        summary = station.stop_episode()
        station.sync_recorder()
    assert summary.policy_unavailable_ticks > 0
    episode = read_episode(summary.path)
    avail = episode.columns["policy_available"]
    assert not avail.all() and avail[-1]
    held = episode.columns["executed_action"][~avail]
    np.testing.assert_array_equal(held[:, :6], 0.0)
    assert episode.footer is not None
    assert episode.footer.metadata["policy_unavailable_ticks"] == int((~avail).sum())


def test_discard_keeps_file_and_events(tmp_path: Path) -> None:
    events: list[EpisodeEvent] = []
    with Station(fast_config(tmp_path), FakeAdapter(), ScriptedPolicy()) as station:
        station.add_episode_listener(events.append)
        start(station, "ep-d")
        for _ in range(5):
            station.loop.tick()
        station.discard_episode()
        station.sync_recorder()
        with pytest.raises(StationError, match="already exists"):
            start(station, "ep-d")
    episode = read_episode(tmp_path / "episodes" / "ep-d.episode")
    assert episode.footer is not None and episode.footer.reason == "discarded" and episode.n_ticks == 5
    assert [e.kind for e in events] == ["started", "stopped"]
    assert events[1].reason == "discarded" and events[1].n_ticks == 5


def test_emergency_stop_holds_and_blocks_new_episodes(tmp_path: Path) -> None:
    adapter = FakeAdapter()
    with Station(fast_config(tmp_path), adapter, ScriptedPolicy()) as station:
        start(station)
        station.loop.tick()
        station.emergency_stop()
        assert adapter.estopped and not station.episode_running
        station.loop.tick()
        assert station.snapshot().episode_state == "estopped"
        with pytest.raises(StationError, match="emergency stop"):
            start(station, "ep-2")
        station.clear_emergency_stop()
        start(station, "ep-3")
        station.loop.tick()
        assert station.snapshot().episode_state == "running"


def test_mode_switch_validated_and_refused_mid_episode(tmp_path: Path) -> None:
    with Station(fast_config(tmp_path), FakeAdapter(), ScriptedPolicy()) as station:
        with pytest.raises(ValueError, match="valid:"):
            station.set_mode("nope")
        station.set_mode("hg_dagger")
        station.loop.tick()
        assert station.snapshot().mode == "hg_dagger"
        start(station)
        with pytest.raises(StationError, match="stop it first"):
            station.set_mode("teleop")


def test_realtime_thread_keeps_deadlines_and_holds_on_close(tmp_path: Path) -> None:
    adapter = FakeAdapter()
    policy = ScriptedPolicy(latency_s=0.02)
    config = StationConfig(recorder_dir=tmp_path / "ep", loop=LoopConfig(control_rate_hz=100.0))
    station = Station(config, adapter, policy)
    station.start()
    try:
        start(station)
        time.sleep(1.0)
        summary = station.stop_episode()
    finally:
        station.close()
    assert adapter.n_holds >= 1
    episode = read_episode(summary.path)
    assert 60 <= episode.n_ticks <= 110
    assert episode.columns["policy_available"].mean() > 0.95  # the broker asked early enough
    t = episode.columns["t_monotonic_s"]
    assert np.median(np.diff(t)) == pytest.approx(0.01, abs=0.002)


def test_loop_is_never_blocked_by_slow_inference(tmp_path: Path) -> None:
    """A 100 ms inference on a 30 Hz loop: ticks stay on time; the broker requests early."""
    adapter = FakeAdapter()
    policy = ScriptedPolicy(latency_s=0.1, horizon=16, n_action_steps=8)
    config = StationConfig(recorder_dir=tmp_path / "ep")
    with Station(config, adapter, policy) as station:
        start(station)
        done = threading.Event()
        done.wait(1.5)
        summary = station.stop_episode()
    episode = read_episode(summary.path)
    lateness = episode.columns["lateness_s"]
    assert np.median(lateness) < 0.005
    assert episode.columns["policy_available"].mean() > 0.95


def test_training_target_switches_between_episodes_only(tmp_path: Path) -> None:
    from server.core.arbitration import TrainingTarget
    from server.station.control_loop import ControlLoopError

    station = Station(fast_config(tmp_path), FakeAdapter(), ScriptedPolicy())
    station.start()
    try:
        station.set_training_target("human")
        assert station.config.arbitration.training_target is TrainingTarget.HUMAN
        assert station.loop.config.arbitration.training_target is TrainingTarget.HUMAN
        with pytest.raises(StationError, match="blended"):
            station.set_training_target("nonsense")
        start(station, "t1")
        with pytest.raises((StationError, ControlLoopError)):
            station.set_training_target("blended")
        station.stop_episode()
    finally:
        station.close()


class _KeepStats:
    def __init__(self) -> None:
        self.stats: list[Any] = []

    def on_tick(self, stats: Any) -> None:
        self.stats.append(stats)


def test_tick_stats_say_when_the_loop_thread_was_not_running(tmp_path: Path) -> None:
    """A tick that blocks (here the adapter sleeps in observe) shows up as off-CPU time with a
    voluntary context switch; the CPU time never exceeds the tick's wall time."""
    observer = _KeepStats()
    adapter = FakeAdapter(FakeConfig(observe_latency_s=0.03))
    with Station(fast_config(tmp_path), adapter, ScriptedPolicy(), observer=observer) as station:
        start(station)
        for _ in range(3):
            station.loop.tick()
        station.stop_episode()
    ticks = [s for s in observer.stats if s.in_episode]
    assert len(ticks) == 3
    for stats in ticks:
        assert 0.0 <= stats.work_usage.cpu_s <= stats.work_s + 1e-3
    for stats in ticks[1:]:  # the first tick acts on the reset's observation and does not observe
        assert stats.off_cpu_s >= 0.025  # the 30 ms sleep, less timer slack
        if sys.platform == "linux":
            assert stats.work_usage.voluntary_switches >= 1
