"""Per-episode metrics read from real episode files, the training data, and result aggregation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from server.analysis import AnalysisError
from server.analysis.episode_metrics import (
    EpisodeMetrics,
    TrainingData,
    compute_episode_metrics,
    method_of,
)
from server.analysis.interventions import Intervention
from server.analysis.results import ExperimentResults, alpha_by_method, success_table
from server.core.episode_format import EpisodeFooter, EpisodeSource
from server.core.episode_reader import read_episode
from tests.analysis.synthetic import RATE_HZ, arbitrated_columns, demo_columns, header, write_columns

FOOTER = EpisodeFooter(n_ticks=0, ended_unix_s=0.0, reason="stopped")


def _collection(tmp_path: Path, name: str, mode: str, spans: list[tuple[int, int]], n: int = 60) -> Path:
    cols = arbitrated_columns(n, spans, mode)
    return write_columns(
        tmp_path, header(name, EpisodeSource.COLLECTION, mode, seed=1, metadata={"round": 1}), cols, FOOTER
    )


def test_method_naming_rules() -> None:
    assert method_of(header("a", EpisodeSource.COLLECTION, "hg_dagger")) == "hg_dagger"
    assert (
        method_of(header("a", EpisodeSource.COLLECTION, metadata={"training_target": "human"}))
        == "human_action_targets"
    )
    assert (
        method_of(header("a", EpisodeSource.COLLECTION, metadata={"method": "fixed_alpha_0.3"}))
        == "fixed_alpha_0.3"
    )


def test_metrics_of_a_recorded_hg_dagger_episode(tmp_path: Path) -> None:
    path = _collection(tmp_path, "hg", "hg_dagger", [(10, 20), (40, 45)])
    episode = read_episode(path)
    m = compute_episode_metrics(episode)
    assert (m.method, m.round, m.seed, m.source) == ("hg_dagger", 1, 1, "collection")
    assert m.intervention_steps == 15 and m.n_interventions == 2
    assert m.onset_ticks == [10, 40] and m.release_ticks == [20, 45]
    policy, human = np.array([0.6, 0.0, 0.1]), np.array([0.0, 0.8, 0.0])
    # Onset: alpha 1 -> 0.5 in every group (the gate takes all DoFs), so a jumps by 0.5 |h - r|.
    assert m.discontinuity_start == pytest.approx([0.5 * np.linalg.norm(human - policy)] * 2)
    # Release: alpha returns to 1 at once; before it, alpha = 0.5^10 (first) / 0.5^5 (second).
    ends = [(1 - 0.5**10) * np.linalg.norm(human - policy), (1 - 0.5**5) * np.linalg.norm(human - policy)]
    assert m.discontinuity_end == pytest.approx(ends)
    assert m.response_latency_s == pytest.approx([2 / RATE_HZ, 2 / RATE_HZ])
    # Alpha of the controlled group (xy; the gate moves every group alike) at each step.
    alphas = [0.5**k for k in range(1, 11)] + [0.5**k for k in range(1, 6)]
    assert m.alpha_summary.n == 15 and m.alpha_summary.mean == pytest.approx(np.mean(alphas))
    assert m.magnitude_total == pytest.approx(15 * 0.8)
    assert m.collection_time_s == pytest.approx(60 / RATE_HZ)
    assert math.isnan(m.state_distance_mean) and m.trajectory_distance == []  # no training data given


def test_blending_only_takes_the_controlled_group(tmp_path: Path) -> None:
    m = compute_episode_metrics(read_episode(_collection(tmp_path, "bd", "blendagger", [(10, 20)])))
    hg = compute_episode_metrics(read_episode(_collection(tmp_path, "hg", "hg_dagger", [(10, 20)])))
    assert m.alpha_summary.n == 10  # xy only: z and rot stay with the policy
    assert m.mean_of("discontinuity_end") < hg.mean_of("discontinuity_end")  # smoother release too


def test_training_data_is_demos_plus_earlier_interventions(tmp_path: Path) -> None:
    demo = read_episode(write_columns(tmp_path, header("d0", EpisodeSource.DEMO), demo_columns(40), FOOTER))
    earlier = read_episode(_collection(tmp_path, "c0", "blendagger", [(5, 12), (30, 33)]))
    training = TrainingData.from_episodes([demo], [earlier])
    assert [t.shape[0] for t in training.trajectories] == [40, 7, 3]
    np.testing.assert_allclose(training.trajectories[1], earlier.observation["robot0_joint_pos"][5:12])
    later = read_episode(_collection(tmp_path, "c1", "blendagger", [(20, 30)]))
    m = compute_episode_metrics(later, training)
    assert m.state_distance_mean >= 0.0 and 0.0 <= m.ood_share <= 1.0
    assert len(m.trajectory_distance) == 1 and m.trajectory_distance[0] is not None
    # An intervention copied from the training data is at distance 0 from it.
    copy = TrainingData.from_episodes([demo, later])
    assert compute_episode_metrics(later, copy).trajectory_distance == [0.0]
    with pytest.raises(AnalysisError):
        TrainingData(())


def test_missing_joint_observation_is_a_clear_error(tmp_path: Path) -> None:
    from server.analysis.episode_metrics import MetricsConfig

    episode = read_episode(_collection(tmp_path, "x", "blendagger", [(5, 9)]))
    training = TrainingData((np.zeros((20, 7)),))
    with pytest.raises(AnalysisError, match="joint_pos_missing"):
        compute_episode_metrics(episode, training, MetricsConfig(joint_key="joint_pos_missing"))


def _evaluation(method: str, round_: int, seed: int, success: bool, subtask: int) -> EpisodeMetrics:
    return EpisodeMetrics(
        episode_id=f"{method}-{round_}-{seed}-{success}-{subtask}",
        source="evaluation",
        task="lift",
        method=method,
        round=round_,
        seed=None,
        training_seed=seed,
        participant=None,
        n_ticks=10,
        collection_time_s=1.0,
        success=success,
        highest_subtask=subtask,
    )


def test_success_table_per_seed_and_highest_subtask(tmp_path: Path) -> None:
    episodes = [
        _evaluation("blendagger", 1, 0, True, 2),
        _evaluation("blendagger", 1, 0, False, 1),
        _evaluation("blendagger", 1, 1, True, 2),
        _evaluation("blendagger", 1, 1, True, 2),
    ]
    results = ExperimentResults(tuple(episodes))
    cell = success_table(results)["blendagger"][1]
    assert cell.per_seed == {0: 0.5, 1: 1.0}
    assert cell.summary.mean == pytest.approx(0.75) and cell.summary.sd == pytest.approx(math.sqrt(0.125))
    assert cell.highest_subtask_share == {1: 0.25, 2: 0.75}
    path = tmp_path / "results.json"
    results.to_json(path)

    def refuse(token: str) -> None:
        raise AssertionError(f"non-standard JSON token {token}")

    json.loads(path.read_text(), parse_constant=refuse)  # nan is written as null
    back = ExperimentResults.from_json(path)
    assert math.isnan(back.episodes[0].state_distance_mean) and math.isnan(back.episodes[0].alpha[1])
    # Compared through JSON text: the nan placeholders never compare equal as floats.
    assert [json.dumps(e.to_dict()) for e in back.episodes] == [json.dumps(e.to_dict()) for e in episodes]


def test_alpha_pooling_across_episodes(tmp_path: Path) -> None:
    a = compute_episode_metrics(read_episode(_collection(tmp_path, "a", "hg_dagger", [(10, 12)])))
    b = compute_episode_metrics(read_episode(_collection(tmp_path, "b", "hg_dagger", [(10, 11)])))
    pooled = alpha_by_method(ExperimentResults((a, b)))["hg_dagger"]
    values = [0.5, 0.25, 0.5]
    assert pooled.n == 3 and pooled.mean == pytest.approx(np.mean(values))
    assert pooled.sd == pytest.approx(np.std(values, ddof=1))
    assert Intervention(10, 12).length == 2
