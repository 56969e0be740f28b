"""The study analysis on synthetic study exports (the layout of docs/user-study.md): the report's
measures, the routing of skewed paired differences to the signed-rank BF, Cronbach's alpha per
Likert scale, and excluded participants left out and listed; ``blendagger analyze-study``."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from server.analysis.exceptions import AnalysisError
from server.analysis.signed_rank_bf import SignedRankConfig
from server.analysis.study_comparison import StudyComparisonConfig, compare_measure
from server.analysis.study_pipeline import COMPLETION_TIME, Observation, read_export, trial_observations
from server.analysis.study_report import StudyAnalysisConfig, analyze_study
from server.cli.main import main
from tests.analysis.study_export import METHODS, POLICIES, SyntheticStudy, write_study_export

FAST = StudyComparisonConfig(signed_rank=SignedRankConfig(n_samples=300, n_burnin=50, n_chains=2))


def _observations(differences: list[float], measure: str = "m") -> list[Observation]:
    out = []
    for i, d in enumerate(differences):
        for policy in POLICIES:
            out.append(Observation(f"P{i}", "hg_dagger", policy, measure, 10.0 + i % 3))
            out.append(Observation(f"P{i}", "blendagger", policy, measure, 10.0 + i % 3 + d))
    return out


def test_skewed_differences_route_to_the_signed_rank_test() -> None:
    skewed = [0.1, 0.12, 0.15, 0.11, 0.13, 0.14, 0.1, 0.12, 8.0, 0.16]
    result = compare_measure(_observations(skewed), "m", "blendagger", "hg_dagger", FAST)
    assert result.skewed and result.shapiro_p < 0.05
    assert result.test == "signed rank" and result.bf10 == result.signed_rank_bf10 > 3
    assert result.n_participants == 10 and math.isfinite(result.anova_bf10)


def test_normal_differences_read_the_rm_anova() -> None:
    normal = list(np.random.default_rng(2).normal(1.0, 0.5, 12))
    result = compare_measure(_observations(normal), "m", "blendagger", "hg_dagger", FAST)
    assert not result.skewed and result.shapiro_p > 0.05 and math.isnan(result.signed_rank_bf10)
    assert result.test == "RM-ANOVA" and result.bf10 == result.anova_bf10 > 3
    assert result.a.mean - result.b.mean == pytest.approx(float(np.mean(normal)))


@pytest.fixture(scope="module")
def analysed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("study")
    export = write_study_export(root / "export")
    out = root / "report"
    analyze_study(export, out, config=StudyAnalysisConfig(comparison=FAST))
    return export, out


def test_report_has_every_measure_and_lists_the_excluded(analysed: tuple[Path, Path]) -> None:
    _, out = analysed
    text = (out / "study_report.md").read_text()
    for heading in (
        "## Excluded participants",
        "## Success during collection",
        "## Completion time on successful",
        "## Workload: NASA-TLX",
        "## Likert scales",
        "## Bayes factors (participant level)",
    ):
        assert heading in text
    assert "| P07 | expert: maximum robotics experience |" in text
    assert "participants analysed: 6; excluded: 1" in text
    results = json.loads((out / "study_results.json").read_text())
    by_measure = {c["measure"]: c for c in results["comparisons"]}
    for measure in (
        "success",
        "completion_time_s",
        "tlx_weighted",
        "tlx_raw",
        "likert:knew_when",
        "likert:smoothness",
        "intervention_steps",
        "discontinuity_start",
    ):
        assert measure in by_measure, measure
        assert by_measure[measure]["method_a"] == "blendagger" and by_measure[measure]["n_participants"] == 6
    # one participant is 9 s faster, the others about half a second: skewed -> rank test
    time = by_measure["completion_time_s"]
    assert time["skewed"] and time["test"] == "signed rank" and time["bf10"] > 3
    assert by_measure["tlx_weighted"]["a"]["mean"] < by_measure["tlx_weighted"]["b"]["mean"]
    assert results["excluded"] == [{"participant": "P07", "reason": "expert: maximum robotics experience"}]
    assert (out / "episodes" / "report.md").is_file()  # the per-episode analysis, participant random
    assert "participant random" in (out / "episodes" / "report.md").read_text()


def test_cronbach_alpha_separates_coherent_from_incoherent_scales(analysed: tuple[Path, Path]) -> None:
    _, out = analysed
    alphas = json.loads((out / "study_results.json").read_text())["alphas"]
    assert set(alphas) == {"knew_when", "willing", "helped", "smoothness"}
    assert alphas["knew_when"]["alpha"] > 0.8 and alphas["smoothness"]["alpha"] > 0.8
    assert alphas["helped"]["alpha"] < 0.5  # its items were answered at random
    assert alphas["knew_when"]["n"] == 6 * len(METHODS) * len(POLICIES)  # one row per trial-set questionnaire


def test_excluded_participants_and_practice_are_left_out(analysed: tuple[Path, Path]) -> None:
    export, _ = analysed
    study = read_export(export)
    observations = trial_observations(study)
    assert {o.participant for o in observations} == {f"P0{i}" for i in range(1, 7)}
    times = [o for o in observations if o.measure == COMPLETION_TIME]
    successes = [t for t in study.study_trials() if t.success]
    assert len(times) == len(successes)  # completion time on successful trials only
    assert all(t.kind == "trial" for t in study.study_trials())


def test_cli_writes_the_report(tmp_path: Path) -> None:
    export = write_study_export(
        tmp_path / "export",
        SyntheticStudy(
            participants=("A1", "A2", "A3", "A4"), time_gain_s=(0.5, 0.6, 0.4, 0.55), episodes=False
        ),
    )
    assert main(["analyze-study", str(export), "--out", str(tmp_path / "out")]) == 0
    text = (tmp_path / "out" / "study_report.md").read_text()
    assert "NASA-TLX, weighted" in text and "Cronbach" in text


def test_bad_exports_get_a_clear_error(tmp_path: Path) -> None:
    export = write_study_export(tmp_path / "export", SyntheticStudy(episodes=False))
    (export / "scores.csv").unlink()
    with pytest.raises(AnalysisError, match=r"scores\.csv"):
        analyze_study(export, tmp_path / "out")
    rows = list(csv.DictReader((export / "trials.csv").open()))
    rows[0]["success"] = "maybe"
    with (export / "trials.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    with pytest.raises(AnalysisError, match=r"trials\.csv line 2"):
        read_export(export)
    assert main(["analyze-study", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
