"""Method comparisons: what is paired with what, which rounds count, and the reading."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from server.analysis import AnalysisError
from server.analysis.comparison import Comparison, compare
from server.analysis.episode_metrics import EpisodeMetrics
from server.analysis.interventions import segment_interventions
from server.analysis.results import ExperimentResults


def _episode(
    method: str, round_: int, seed: int | None, steps: int, onset: list[int], task: str = "lift"
) -> EpisodeMetrics:
    return EpisodeMetrics(
        episode_id=f"{method}-{round_}-{seed}-{task}",
        source="collection",
        task=task,
        method=method,
        round=round_,
        seed=seed,
        training_seed=None,
        participant=None,
        n_ticks=100,
        collection_time_s=100 / 30,
        success=None,
        highest_subtask=None,
        intervention_steps=steps,
        onset_ticks=onset,
    )


def _study(offset: float) -> ExperimentResults:
    rng = np.random.default_rng(1)
    episodes = []
    for round_ in (1, 2, 3):
        for seed in range(6):
            base = 40 + 5 * seed + rng.normal(0, 1)
            episodes.append(_episode("blendagger", round_, seed, round(base), [10 + round_]))
            steps = round(base + offset + rng.normal(0, 2))
            episodes.append(_episode("hg_dagger", round_, seed, steps, [10 + round_ + seed % 2]))
    return ExperimentResults(tuple(episodes))


def _row(results: ExperimentResults, metric: str) -> Comparison:
    [row] = compare(results, metrics=[metric])
    return row


def test_a_clear_difference_is_evidence_for_an_effect() -> None:
    row = _row(_study(offset=12.0), "intervention_steps")
    assert (row.method_a, row.method_b) == ("blendagger", "hg_dagger")
    assert row.pairing == "seed (n=18)"
    assert row.anova_bf10 > 10 and row.bic_bf10 > 10
    # Pairing on the seed (the same initial scene) removes the between-scene variance.
    assert row.paired_bf10 > 1e6 > row.anova_bf10
    assert row.interpretation == "evidence for an effect"
    assert row.mean_b - row.mean_a == pytest.approx(12.0, abs=0.5)


def test_intervention_timing_uses_the_first_round_only() -> None:
    row = _row(_study(offset=0.0), "onset_ticks")
    assert row.n_a == row.n_b == 6  # round 1 of each method
    assert row.mean_a == pytest.approx(11.0) and row.mean_b == pytest.approx(11.5)


def test_unmatched_seeds_fall_back_to_cell_means() -> None:
    episodes = [_episode("blendagger", r, 100 + r, 10 + r, [1]) for r in (1, 2, 3)]
    episodes += [_episode("hg_dagger", r, 200 + r, 14 + r + (r == 2), [1]) for r in (1, 2, 3)]
    row = _row(ExperimentResults(tuple(episodes)), "intervention_steps")
    assert row.pairing == "cell (n=3)"
    assert math.isfinite(row.paired_bf10)


def test_episodes_without_a_value_are_left_out() -> None:
    results = _study(offset=3.0)
    row = _row(results, "discontinuity_start")  # no episode has interventions recorded here
    assert row.n_a == row.n_b == 0 and math.isnan(row.anova_bf10)
    assert row.interpretation == "not computed"


def test_reference_must_exist_and_single_methods_compare_nothing() -> None:
    results = _study(offset=0.0)
    with pytest.raises(AnalysisError, match="only_magnitude"):
        compare(results, reference="only_magnitude", metrics=["intervention_steps"])
    with pytest.raises(AnalysisError, match="valid"):
        compare(results, metrics=["smoothness"])
    alone = ExperimentResults(tuple(e for e in results.episodes if e.method == "blendagger"))
    assert compare(alone) == []
    with pytest.raises(AnalysisError):
        compare(results, block="room", metrics=["intervention_steps"])


@given(st.lists(st.booleans(), max_size=40))
def test_segments_tile_the_intervention_steps_exactly(mask: list[bool]) -> None:
    segments = segment_interventions(np.array(mask, dtype=bool))
    rebuilt = np.zeros(len(mask), dtype=bool)
    for iv in segments:
        assert iv.length >= 1 and not rebuilt[iv.start : iv.stop].any()
        rebuilt[iv.start : iv.stop] = True
    assert rebuilt.tolist() == mask
    # maximal runs: a gap separates consecutive interventions
    assert all(b.start > a.stop for a, b in itertools.pairwise(segments))
