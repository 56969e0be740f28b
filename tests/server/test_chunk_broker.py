"""The chunk broker: replanning cadence, latency compensation, failure handling."""

from __future__ import annotations

import re
import time

import numpy as np
import numpy.typing as npt
import pytest

from server.core.policy import ActionChunk, Observation
from server.station.chunk_broker import ChunkBroker
from server.station.settings import BrokerConfig
from tests.server.fakes import ScriptedPolicy

PERIOD_S = 1 / 30


class IndexPolicy(ScriptedPolicy):
    """actions[k, 0] = k / 100, so a recorded action tells which chunk index was used."""

    def infer(self, history: list[Observation]) -> ActionChunk:
        chunk = super().infer(history)
        actions = chunk.actions.copy()
        actions[:, 0] = np.arange(actions.shape[0]) / 100.0
        return ActionChunk(actions, chunk.confidence, chunk.timings_ms, chunk.checkpoint_id)


def obs(t: int) -> dict[str, npt.NDArray[np.float64]]:
    return {k: np.full(shape, float(t)) for k, shape in ScriptedPolicy().spec.observation_shapes.items()}


def test_synchronous_replans_every_n_actions_with_fresh_history() -> None:
    policy = IndexPolicy(obs_history=2)
    broker = ChunkBroker(policy, BrokerConfig(synchronous=True), PERIOD_S)
    broker.reset()
    assert broker.prime(0, obs(0))
    used = []
    for t in range(0, 24):
        step = broker.step(t, obs(t), already_pushed=t == 0)
        assert step.action is not None
        used.append(round(step.action[0] * 100))
    assert used == list(range(8)) * 3
    assert policy.n_infer == 3
    # The history of the request at tick 8 is ticks 7 and 8, oldest first.
    np.testing.assert_array_equal([h["robot0_eef_pos"][0] for h in policy.histories[1]], [7.0, 8.0])


def test_asynchronous_latency_compensation_skips_past_actions() -> None:
    """100 ms inference at 30 Hz: each new chunk starts ~3 actions in, never at 0."""
    policy = IndexPolicy(latency_s=0.1, horizon=16, n_action_steps=8)
    broker = ChunkBroker(policy, BrokerConfig(initial_latency_s=0.1), PERIOD_S)
    broker.start()
    try:
        broker.reset()
        assert broker.prime(0, obs(0))
        indices = []
        start = time.monotonic()
        for t in range(1, 90):
            time.sleep(max(0.0, start + t * PERIOD_S - time.monotonic()))
            step = broker.step(t, obs(t))
            assert step.action is not None, f"tick {t}: {step.hold_reason}"
            indices.append(round(step.action[0] * 100))
            assert step.planned.shape[0] == 16 - indices[-1]
    finally:
        broker.close()
    # Switches happen where the index drops; the first index of every later chunk is > 0
    # (the actions already in the past on arrival were skipped).
    firsts = [indices[i] for i in range(1, len(indices)) if indices[i] < indices[i - 1]]
    assert firsts and min(firsts) >= 1
    assert max(indices) < 16
    assert broker.lead_ticks >= 3


def test_a_policy_slower_than_its_chunk_holds_and_says_by_how_much() -> None:
    """0.3 s inference, 6-action chunks (0.2 s at 30 Hz): every chunk after the primed one
    arrives after its horizon, is dropped, and the hold reason gives the figures."""
    policy = ScriptedPolicy(latency_s=0.3, horizon=6, n_action_steps=3)
    broker = ChunkBroker(policy, BrokerConfig(initial_latency_s=0.05), PERIOD_S)
    broker.start()
    try:
        broker.reset()
        assert broker.prime(0, obs(0))
        start, steps = time.monotonic(), []
        for t in range(1, 45):
            time.sleep(max(0.0, start + t * PERIOD_S - time.monotonic()))
            steps.append(broker.step(t, obs(t)))
    finally:
        broker.close()
    assert all(s.action is not None for s in steps[:5]) and not any(s.available for s in steps[6:])
    assert broker.n_late_chunks >= 1
    reason = steps[-1].hold_reason
    assert reason.startswith("policy chunk exhausted (inference too slow): late chunks dropped: ")
    took = re.search(r"the last reply took (\d+\.\d+) s, a chunk lasts 0\.20 s", reason)
    assert took is not None and float(took.group(1)) >= 0.29, reason


def test_invalid_chunk_is_a_failure() -> None:
    class NanPolicy(ScriptedPolicy):
        def infer(self, history: list[Observation]) -> ActionChunk:
            chunk = super().infer(history)
            actions = chunk.actions.copy()
            actions[3, 2] = np.nan
            return ActionChunk(actions, chunk.confidence)

    broker = ChunkBroker(NanPolicy(), BrokerConfig(synchronous=True), PERIOD_S)
    broker.reset()
    assert not broker.prime(0, obs(0))
    step = broker.step(0, obs(0), already_pushed=True)
    assert step.action is None and "invalid chunk" in step.hold_reason


def test_without_hold_on_failure_the_buffer_is_used_up() -> None:
    policy = ScriptedPolicy(horizon=16, n_action_steps=8)
    config = BrokerConfig(synchronous=True, hold_on_failure=False, retry_backoff_s=1e-6, max_backoff_s=1e-6)
    broker = ChunkBroker(policy, config, PERIOD_S)
    broker.reset()
    assert broker.prime(0, obs(0))
    policy.down()
    available = [broker.step(t, obs(t), already_pushed=t == 0).available for t in range(20)]
    assert available == [True] * 16 + [False] * 4


@pytest.mark.parametrize("bad", [{"replan_every": 0}, {"latency_ema": 1.0}, {"request_timeout_s": 0.0}])
def test_config_validation(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        BrokerConfig(**bad)  # type: ignore[arg-type]
