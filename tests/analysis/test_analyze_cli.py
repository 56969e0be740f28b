"""``blendagger analyze`` end to end on small synthetic episodes written with ``EpisodeWriter``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from server.analysis.results import ExperimentResults
from server.cli.main import main
from server.core.episode_format import EpisodeFooter, EpisodeSource
from tests.analysis.synthetic import arbitrated_columns, demo_columns, header, write_columns

METHODS = ("blendagger", "hg_dagger")


def _footer(success: bool | None = None, subtask: int | None = None) -> EpisodeFooter:
    return EpisodeFooter(
        n_ticks=0,
        ended_unix_s=0.0,
        reason="success" if success else "stopped",
        success=success,
        highest_subtask=subtask,
    )


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("study")
    demos, episodes = root / "demos", root / "episodes"
    rng = np.random.default_rng(0)
    for i in range(3):
        start = rng.normal(0, 0.05, 7)
        write_columns(demos, header(f"demo{i}", EpisodeSource.DEMO), demo_columns(60, start), _footer())
    for method in METHODS:
        for round_ in (1, 2):
            for seed in (100, 101, 102):
                spans = [(10 + seed % 3, 22 + round_), (38, 44 + seed % 2)]
                cols = arbitrated_columns(60, spans, method, start=np.full(7, 0.01 * (seed - 100)))
                meta = {"round": round_}
                name = f"{method}-r{round_}-s{seed}"
                write_columns(
                    episodes / method,
                    header(name, EpisodeSource.COLLECTION, method, seed=seed, metadata=meta),
                    cols,
                    _footer(),
                )
        for round_ in (0, 1, 2):
            for training_seed in (0, 1):
                for k in range(4):
                    success = (k + round_ + (method == "blendagger")) % 3 == 0
                    meta = {"round": round_, "training_seed": training_seed}
                    name = f"eval-{method}-r{round_}-t{training_seed}-{k}"
                    head = header(name, EpisodeSource.EVALUATION, method, seed=1000 + k, metadata=meta)
                    write_columns(
                        episodes / "eval",
                        head,
                        {"joints": np.zeros((3, 7))},
                        _footer(success, 3 if success else k % 3),
                    )
    return demos, episodes


def test_analyze_writes_the_report(
    study: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    demos, episodes = study
    out = tmp_path / "report"
    assert main(["analyze", "--episodes", str(episodes), "--training", str(demos), "--out", str(out)]) == 0
    assert "report:" in capsys.readouterr().out
    report = (out / "report.md").read_text()
    for needle in (
        "## Task `lift`",
        "Responsiveness (s)",
        "Bayes factors between methods",
        "Action discontinuity, intervention start",
        "Trajectory distance to training data",
        "Intervention timing, start (round 1, ticks)",
        "| blendagger |",
        "| hg_dagger |",
    ):
        assert needle in report, needle
    for figure in ("alpha_example.png", "success_lift.png", "discontinuity_lift.png", "trajectory_lift.png"):
        assert (out / figure).stat().st_size > 1000, figure
        assert f"]({figure})" in report

    results = ExperimentResults.from_json(out / "results.json")
    assert json.loads((out / "results.json").read_text())["notes"]["command"].startswith("blendagger analyze")
    collections = results.collections()
    assert len(collections) == 12 and len(results.evaluations()) == 48
    by_method = {m: [e for e in collections if e.method == m] for m in METHODS}
    # Every collection episode got the distance metrics from its lineage's training data.
    assert all(np.isfinite(e.state_distance_mean) and e.trajectory_distance for e in collections)
    # The gate hands control back at once: a larger jump at release than blending does.
    end = {m: np.mean([e.mean_of("discontinuity_end") for e in eps]) for m, eps in by_method.items()}
    assert end["hg_dagger"] > end["blendagger"]


def test_analyze_without_demos_still_reports(
    study: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, episodes = study
    out = tmp_path / "report"
    assert main(["analyze", "--episodes", str(episodes / "hg_dagger"), "--out", str(out)]) == 0
    assert "no demonstrations found" in capsys.readouterr().err
    assert "Responsiveness (s)" in (out / "report.md").read_text()


def test_analyze_refuses_a_missing_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "--episodes", str(tmp_path / "nope"), "--out", str(tmp_path / "r")]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_analyze_merges_results_files_without_duplicates(study: tuple[Path, Path], tmp_path: Path) -> None:
    demos, episodes = study
    first = tmp_path / "first"
    assert main(["analyze", "--episodes", str(episodes / "eval"), "--out", str(first)]) == 0
    second = tmp_path / "second"
    argv = [
        "analyze",
        "--episodes",
        str(episodes / "hg_dagger"),
        "--training",
        str(demos),
        "--out",
        str(second),
    ]
    assert (
        main([*argv, "--results", str(first / "results.json"), "--results", str(first / "results.json")]) == 0
    )
    merged = ExperimentResults.from_json(second / "results.json")
    assert len(merged.evaluations()) == 48 and len(merged.collections()) == 6
    assert len({e.episode_id for e in merged.episodes}) == len(merged.episodes)
