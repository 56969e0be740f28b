"""The report's training-loss section: every checkpoint's ``losses.csv`` under the analysed
folders (or named), one figure and a table, malformed logs listed rather than fatal."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from server.analysis.pipeline import analyze_folders
from server.analysis.training_curves import FIGURE_NAME, find_loss_logs, load_curves
from server.core.episode_format import EpisodeFooter, EpisodeSource
from server.core.loss_log import LOSS_LOG_NAME, LossLogWriter, LossRow
from tests.analysis.synthetic import arbitrated_columns, demo_columns, header, write_columns

pytest.importorskip("matplotlib")


def _write_log(checkpoint: Path, steps: int, first_loss: float) -> Path:
    with LossLogWriter(checkpoint / LOSS_LOG_NAME) as writer:
        for step in range(1, steps + 1):
            writer.append(LossRow(step, first_loss / step, 1e-4, 500.0, 0.01 * step))
    return checkpoint / LOSS_LOG_NAME


def _experiment(root: Path) -> tuple[Path, Path]:
    """An experiment's layout: demos, base/checkpoint, methods/<m>/round_1/{episodes, seed_0/checkpoint}."""
    footer = EpisodeFooter(n_ticks=0, ended_unix_s=0.0, reason="stopped")
    write_columns(root / "demos", header("demo0", EpisodeSource.DEMO), demo_columns(40), footer)
    for method in ("blendagger", "hg_dagger"):
        round_dir = root / "methods" / method / "round_1"
        head = header(f"{method}-r1", EpisodeSource.COLLECTION, method, metadata={"round": 1})
        write_columns(round_dir / "episodes", head, arbitrated_columns(40, [(5, 15)], method), footer)
        _write_log(round_dir / "seed_0" / "checkpoint", 30, 2.0)
    _write_log(root / "base" / "checkpoint", 60, 4.0)
    return root / "methods", root / "base" / "checkpoint"


def test_the_report_plots_and_tabulates_every_checkpoint(tmp_path: Path) -> None:
    methods, base = _experiment(tmp_path / "exp")
    torn = methods / "hg_dagger" / "round_1" / "seed_1" / "checkpoint" / LOSS_LOG_NAME
    torn.parent.mkdir(parents=True)
    torn.write_text("not,a,loss,log\n")
    out = tmp_path / "report"
    written = analyze_folders(methods, out, (tmp_path / "exp" / "demos",), checkpoints=(base,))
    report = written.report.read_text()
    assert f"![Training loss]({FIGURE_NAME})" in report and (out / FIGURE_NAME).stat().st_size > 1000
    assert "| base | 60 | 4 | " in report
    assert (
        "| blendagger/round_1/seed_0 | 30 | 2 | " in report and "| hg_dagger/round_1/seed_0 | 30 |" in report
    )
    assert "Loss logs not shown" in report and "hg_dagger/round_1/seed_1" in report and "header" in report


def test_curves_are_found_once_and_labelled_by_their_place(tmp_path: Path) -> None:
    methods, base = _experiment(tmp_path / "exp")
    logs = find_loss_logs([methods, base, methods / "blendagger"])  # overlapping folders
    assert len(logs) == 3
    curves, problems = load_curves(logs)
    assert not problems
    assert sorted(c.label for c in curves) == [
        "base",
        "blendagger/round_1/seed_0",
        "hg_dagger/round_1/seed_0",
    ]
    by_label = {c.label: c.curve for c in curves}
    np.testing.assert_allclose(by_label["base"].loss, 4.0 / np.arange(1, 61))
    assert find_loss_logs([tmp_path / "missing"]) == []


def test_a_report_without_loss_logs_has_no_training_section(tmp_path: Path) -> None:
    methods, _ = _experiment(tmp_path / "exp")
    for log in methods.rglob(LOSS_LOG_NAME):
        log.unlink()
    written = analyze_folders(methods, tmp_path / "report")
    assert "Training loss" not in written.report.read_text()
