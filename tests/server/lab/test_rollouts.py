"""Autonomous evaluation rollouts on the fake adapter with a real reaching policy."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robot_adapters.fake import FakeAdapter
from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_episode
from server.lab.rollouts import RolloutConfig, RolloutRecording, RolloutResult, run_rollouts, summarise
from tests.server.lab.policies import ReachPolicy


class StillPolicy(ReachPolicy):
    """Never moves: no subtask is reached."""

    def infer(self, history):  # type: ignore[no-untyped-def]
        chunk = super().infer(history)
        return type(chunk)(np.zeros_like(chunk.actions), 1.0)


def test_reaching_policy_succeeds_and_is_seeded() -> None:
    progress: list[float] = []
    policy = ReachPolicy()
    with FakeAdapter() as adapter:
        first = run_rollouts(
            policy,
            adapter,
            RolloutConfig(n_rollouts=4, seed=3, max_ticks=300),
            lambda p, _m: progress.append(p),
        )
        second = run_rollouts(ReachPolicy(), adapter, RolloutConfig(n_rollouts=4, seed=3, max_ticks=300))
    assert first.success_rate == 1.0 and first.subtask_rates == (1.0, 1.0) and first.n_subtasks == 2
    assert [r.seed for r in first.rollouts] == [3, 4, 5, 6]
    assert first == second  # same seeds, same rollouts
    assert progress == [0.25, 0.5, 0.75, 1.0]
    assert all(r.n_ticks < 300 for r in first.rollouts)
    assert policy.calls >= sum(r.n_ticks for r in first.rollouts) / 4  # a chunk every n_action_steps


def test_still_policy_times_out() -> None:
    with FakeAdapter() as adapter:
        summary = run_rollouts(StillPolicy(), adapter, RolloutConfig(n_rollouts=2, seed=0, max_ticks=20))
    assert summary.success_rate == 0.0 and summary.subtask_rates == (0.0, 0.0)
    assert [r.n_ticks for r in summary.rollouts] == [20, 20]


def test_summarise_by_hand() -> None:
    results = [
        RolloutResult(0, True, 3, 10),
        RolloutResult(1, False, 1, 50),
        RolloutResult(2, False, 2, 50),
        RolloutResult(3, False, 0, 50),
    ]
    summary = summarise(results, n_subtasks=3)
    assert summary.success_rate == 0.25 and summary.subtask_rates == (0.75, 0.5, 0.25)
    assert summary.mean_highest_subtask == 1.5
    assert summary.to_json()["rollouts"][1] == {
        "seed": 1,
        "success": False,
        "highest_subtask": 1,
        "n_ticks": 50,
        "episode_path": None,
    }
    with pytest.raises(ValueError):
        summarise([], 2)
    with pytest.raises(ValueError):
        RolloutConfig(n_rollouts=0)


def test_rollouts_are_recorded_as_evaluation_episodes(tmp_path: Path) -> None:
    recording = RolloutRecording(tmp_path, task="reach", id_prefix="job7", metadata={"checkpoint_path": "/c"})
    with FakeAdapter() as adapter:
        summary = run_rollouts(
            ReachPolicy(), adapter, RolloutConfig(2, seed=4, max_ticks=300), recording=recording
        )
    for rollout in summary.rollouts:
        assert rollout.episode_path is not None
        episode = read_episode(Path(rollout.episode_path))
        assert episode.header.source == EpisodeSource.EVALUATION and episode.header.seed == rollout.seed
        assert episode.header.mode == "autonomous" and episode.header.metadata["checkpoint_path"] == "/c"
        assert episode.n_ticks == rollout.n_ticks and episode.footer is not None
        assert episode.footer.success is rollout.success and episode.footer.reason == "success"
        assert episode.footer.highest_subtask == 2
        assert (episode.columns["alpha"] == 1.0).all() and not episode.columns["human_present"].any()
        np.testing.assert_array_equal(episode.columns["policy_action"], episode.columns["training_target"])
        assert np.abs(episode.columns["executed_action"]).max() <= 1.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["job7-000-seed4.episode", "job7-001-seed5.episode"]
