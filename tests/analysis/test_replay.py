"""Counterfactual replay of episodes from the real control loop (fake robot, scripted policy)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from server.analysis.exceptions import AnalysisError
from server.analysis.replay import (
    NO_DISTANCE_NOTE,
    OPEN_LOOP,
    LinearConfidence,
    LogisticConfidence,
    as_recorded,
    fit_logistic,
    linear_from_percentiles,
    recorded_distances,
    replay_episode,
)
from server.core.arbitration import ArbitrationConfig, DofGroups, mode_from_name, sigmoid_gate
from server.core.episode_reader import read_episode
from tests.analysis.replay_fixtures import HIGH, LOW, DistancePolicy, record_episode, write_v1_fixture
from tests.server.fakes import ScriptedPolicy

PAPER = ArbitrationConfig()


@pytest.mark.parametrize(
    ("mode", "config"),
    [
        ("blendagger", PAPER),
        ("hg_dagger", PAPER),
        ("fixed_alpha", PAPER),
        ("without_similarity", PAPER),
        ("only_magnitude", PAPER),
        ("teleop", PAPER),
        ("blendagger", ArbitrationConfig(beta=6.0, delta=0.3, ema_lambda=0.7, deadzone=0.05)),
    ],
)
def test_replaying_the_recorded_mode_and_parameters_reproduces_the_recording_exactly(
    tmp_path: Path, mode: str, config: ArbitrationConfig
) -> None:
    path = record_episode(tmp_path, DistancePolicy(), "ep", mode=mode, arbitration=config)
    episode = read_episode(path)
    cols = episode.columns
    assert cols["intervening"].any() and (~cols["intervening"]).any()
    replayed = replay_episode(episode, mode_from_name(mode), config)
    np.testing.assert_array_equal(replayed.alpha, cols["alpha"])
    np.testing.assert_array_equal(replayed.alpha_target, cols["alpha_target"])
    np.testing.assert_array_equal(replayed.blended, cols["blended_action"])  # the gripper included
    np.testing.assert_array_equal(replayed.intervening, cols["intervening"])
    assert replayed.label == OPEN_LOOP and replayed.note == ""
    # the recorded distance is what C was computed from, and re-normalising with the recorded
    # bounds gives the recorded C back
    same = replay_episode(episode, mode_from_name(mode), config, LinearConfidence(LOW, HIGH))
    np.testing.assert_allclose(same.confidence, cols["confidence"], atol=1e-12)
    np.testing.assert_allclose(same.alpha, cols["alpha"], atol=1e-12)


def test_a_held_gripper_is_read_back_from_the_recording(tmp_path: Path) -> None:
    episode = read_episode(record_episode(tmp_path, ScriptedPolicy(), "ep"))
    cols = episode.columns
    # ticks 30-37 of the operator script hold the gripper (+1) while the policy commands -1
    np.testing.assert_array_equal(cols["blended_action"][30:38, 6], 1.0)
    replayed = replay_episode(episode, mode_from_name("without_uncertainty"), PAPER)
    np.testing.assert_array_equal(replayed.blended[30:38, 6], 1.0)
    np.testing.assert_array_equal(replayed.blended[40:, 6], cols["policy_action"][40:, 6])


def test_beta_and_delta_move_alpha_in_the_documented_direction(tmp_path: Path) -> None:
    episode = read_episode(record_episode(tmp_path, ScriptedPolicy(confidence=0.9), "ep"))
    mode = mode_from_name("blendagger")
    base = replay_episode(episode, mode, PAPER)
    controlled = base.intervening
    s, m = episode.columns["similarity"], episode.columns["magnitude"]
    c = episode.columns["confidence"][:, None]
    # delta shifts both sigmoids right: every controlled alpha_tgt falls, and so does alpha
    later = replay_episode(episode, mode, ArbitrationConfig(delta=0.7))
    assert (later.alpha_target[controlled] < base.alpha_target[controlled]).all()
    assert (later.alpha <= base.alpha + 1e-15).all() and (later.alpha < base.alpha).any()
    # beta steepens: alpha_tgt rises where both sigmoid arguments are positive, falls where both are negative
    steep = replay_episode(episode, mode, ArbitrationConfig(beta=20.0))
    both_pos = controlled & (s - m - PAPER.delta > 0) & (c - m - PAPER.delta > 0)
    both_neg = controlled & (s - m - PAPER.delta < 0) & (c - m - PAPER.delta < 0)
    assert both_pos.any() and both_neg.any()
    assert (steep.alpha_target[both_pos] > base.alpha_target[both_pos]).all()
    assert (steep.alpha_target[both_neg] < base.alpha_target[both_neg]).all()
    # lambda: the first intervention tick moves (1 - lambda) of the way from 1 to alpha_tgt
    onset = int(np.flatnonzero(controlled[:, 0])[0])
    slow = replay_episode(episode, mode, ArbitrationConfig(ema_lambda=0.9))
    assert slow.alpha[onset, 0] == pytest.approx(0.9 * 1.0 + 0.1 * slow.alpha_target[onset, 0])
    # deadzone: the 0.3 z push (ticks 24-25) is no intervention under a 0.5 deadzone
    wide = replay_episode(episode, mode, ArbitrationConfig(deadzone=0.5))
    assert base.intervening[24:26, 1].all() and not wide.intervening[24:26, 1].any()


def test_renormalising_c_changes_alpha_as_the_equations_say(tmp_path: Path) -> None:
    episode = read_episode(record_episode(tmp_path, DistancePolicy(), "ep"))
    cols = episode.columns
    d = cols["knn_distance"]
    assert np.isfinite(d).all()
    np.testing.assert_array_equal(cols["knn_bounds"], np.tile([LOW, HIGH], (episode.n_ticks, 1)))
    mode = mode_from_name("blendagger")
    wider = LinearConfidence(0.5, 4.0)
    replayed = replay_episode(episode, mode, PAPER, wider)
    expected_c = 1.0 - np.clip((d - 0.5) / 3.5, 0.0, 1.0)
    np.testing.assert_allclose(replayed.confidence, expected_c, atol=1e-12)
    # alpha_tgt_j = f(S_j, M_j) f(C, M_j) on controlled groups, the paper's equations by hand
    s, m, flags = cols["similarity"], cols["magnitude"], replayed.intervening
    tgt = sigmoid_gate(s, m, PAPER.beta, PAPER.delta) * sigmoid_gate(
        expected_c[:, None], m, PAPER.beta, PAPER.delta
    )
    np.testing.assert_allclose(replayed.alpha_target[flags], tgt[flags], atol=1e-12)
    np.testing.assert_array_equal(replayed.alpha_target[~flags], 1.0)
    # wider bounds -> higher C -> higher alpha wherever C changed and the human intervened
    changed = (expected_c > cols["confidence"])[:, None] & flags
    assert changed.any()
    assert (replayed.alpha_target[changed] > cols["alpha_target"][changed]).all()


def test_percentile_bounds_and_the_fitted_mapping(tmp_path: Path) -> None:
    episodes = [read_episode(record_episode(tmp_path, DistancePolicy(), f"ep{i}", seed=i)) for i in range(2)]
    d = recorded_distances(episodes)
    mapping = linear_from_percentiles(d, 10.0, 90.0)
    assert (mapping.low, mapping.high) == tuple(np.percentile(d, [10.0, 90.0]))
    with pytest.raises(AnalysisError, match="LO < HI"):
        linear_from_percentiles(d, 90.0, 10.0)
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, 4.0, 20_000)
    y = rng.random(x.size) < 1.0 / (1.0 + np.exp(-(-3.0 + 1.5 * x)))
    fitted = fit_logistic(x, y)
    assert fitted.intercept == pytest.approx(-3.0, abs=0.15)
    assert fitted.slope == pytest.approx(1.5, abs=0.1)
    c = fitted(np.array([0.0, 2.0, 4.0]))
    assert c[0] > c[1] > c[2]  # farther from the data: more takeovers, less confidence
    replayed = replay_episode(episodes[0], mode_from_name("blendagger"), PAPER, LogisticConfidence(-3.0, 1.5))
    np.testing.assert_allclose(
        replayed.confidence, 1.0 - 1.0 / (1.0 + np.exp(-(-3.0 + 1.5 * episodes[0].columns["knn_distance"])))
    )
    with pytest.raises(AnalysisError, match="with and without"):
        fit_logistic(x, np.zeros(x.size, dtype=bool))


def test_episodes_without_the_distance_replay_with_c_as_recorded_and_say_so(tmp_path: Path) -> None:
    old = read_episode(write_v1_fixture(tmp_path / "old.episode"))
    assert old.header.format_version == 1
    assert np.isnan(old.columns["knn_distance"]).all() and old.columns["knn_bounds"].shape == (old.n_ticks, 2)
    replayed = replay_episode(old, mode_from_name("blendagger"), PAPER, LinearConfidence(0.1, 0.2))
    np.testing.assert_array_equal(replayed.confidence, old.columns["confidence"])
    assert replayed.note == NO_DISTANCE_NOTE
    # a scripted policy reports no distance either
    scripted = read_episode(record_episode(tmp_path, ScriptedPolicy(), "scripted"))
    assert replay_episode(scripted, mode_from_name("blendagger"), PAPER, LinearConfidence(0.1, 0.2)).note
    assert recorded_distances([old, scripted]).size == 0
    with pytest.raises(AnalysisError, match="knn_distance"):
        linear_from_percentiles(recorded_distances([old]), 10.0, 99.0)


def test_the_recording_as_a_reference_and_a_group_mismatch(tmp_path: Path) -> None:
    episode = read_episode(record_episode(tmp_path, ScriptedPolicy(), "ep"))
    recorded = as_recorded(episode)
    np.testing.assert_array_equal(recorded.alpha, episode.columns["alpha"])
    assert recorded.discontinuity.start.shape == recorded.discontinuity.end.shape
    assert np.isfinite(recorded.discontinuity.start).all()
    two_groups = ArbitrationConfig(groups=DofGroups(names=("a", "b"), indices=((0, 1, 2), (3, 4, 5))))
    with pytest.raises(AnalysisError, match="does not fit"):
        replay_episode(episode, mode_from_name("blendagger"), two_groups)
    with pytest.raises(AnalysisError, match="low < high"):
        LinearConfidence(2.0, 1.0)
