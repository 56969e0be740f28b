"""C during and outside interventions, per method, and the raw distance quantiles."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from server.analysis.confidence_report import QUANTILES, as_dict, confidence_report, markdown
from server.core.episode_reader import read_episode
from tests.analysis.replay_fixtures import HIGH, LOW, DistancePolicy, record_episode, write_v1_fixture
from tests.server.fakes import ScriptedPolicy


def test_confidence_during_and_outside_interventions_per_method(tmp_path: Path) -> None:
    blend = [read_episode(record_episode(tmp_path, DistancePolicy(), f"b{i}", seed=i)) for i in range(2)]
    gate = read_episode(record_episode(tmp_path, ScriptedPolicy(confidence=0.4), "g", mode="hg_dagger"))
    splits = confidence_report([*blend, gate])
    assert [(s.method, s.during) for s in splits] == [
        ("blendagger", True),
        ("blendagger", False),
        ("hg_dagger", True),
        ("hg_dagger", False),
    ]
    for split in splits[:2]:
        c = np.concatenate([e.columns["confidence"] for e in blend])
        d = np.concatenate([e.columns["knn_distance"] for e in blend])
        flags = np.concatenate([e.any_intervening for e in blend])
        keep = flags if split.during else ~flags
        assert split.confidence.n == int(keep.sum()) > 0
        np.testing.assert_allclose(split.confidence.quantiles, np.quantile(c[keep], QUANTILES))
        np.testing.assert_allclose(split.distance.quantiles, np.quantile(d[keep], QUANTILES))
        assert split.at_zero == float((c[keep] == 0.0).mean())
        assert split.at_one == float((c[keep] == 1.0).mean())
        assert split.bounds == (LOW, HIGH)
    # the scripted policy reports a constant C and no distance
    for split in splits[2:]:
        assert split.confidence.quantiles == tuple(0.4 for _ in QUANTILES)
        assert split.distance.n == 0 and split.bounds is None
    text = "\n".join(markdown(splits))
    assert "during interventions" in text and "| hg_dagger | outside |" in text
    assert as_dict(splits[0])["knn_bounds"] == (LOW, HIGH)


def test_episodes_without_the_distance_column_report_c_only(tmp_path: Path) -> None:
    old = read_episode(write_v1_fixture(tmp_path / "old.episode"))
    splits = confidence_report([old])
    assert all(s.distance.n == 0 for s in splits)
    assert sum(s.confidence.n for s in splits) == int(old.columns["policy_available"].sum())
    assert "needs episodes recorded with it" in "\n".join(markdown(splits))
    assert confidence_report([]) == []
