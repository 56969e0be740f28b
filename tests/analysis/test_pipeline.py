"""Loading episode folders: evaluation rollouts are summarised from header and footer only."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from server.analysis import AnalysisError
from server.analysis.pipeline import analyze_episodes, load_episodes
from server.core.episode_format import EpisodeFooter, EpisodeSource
from server.core.episode_reader import read_episode, read_header_footer
from tests.analysis.synthetic import arbitrated_columns, header, write_columns


def _write(tmp_path: Path, name: str, source: EpisodeSource, **meta: object) -> Path:
    cols = arbitrated_columns(40, [(5, 15)], "blendagger")
    footer = EpisodeFooter(n_ticks=0, ended_unix_s=1.0, reason="success", success=True, highest_subtask=2)
    return write_columns(tmp_path, header(name, source, metadata=dict(meta)), cols, footer)


def test_header_footer_reader_agrees_with_the_full_reader(tmp_path: Path) -> None:
    path = _write(tmp_path, "e0", EpisodeSource.EVALUATION, round=2)
    full = read_episode(path)
    head, foot = read_header_footer(path)
    assert head == full.header and foot == full.footer and foot is not None and foot.n_ticks == 40


def test_header_footer_reader_on_torn_and_unclosed_files(tmp_path: Path) -> None:
    path = _write(tmp_path, "e1", EpisodeSource.EVALUATION)
    data = path.read_bytes()
    path.write_bytes(data[:-5])  # a torn footer
    head, foot = read_header_footer(path)
    assert head.episode_id == "e1" and foot is None
    assert read_episode(path).footer is None
    path.write_bytes(data[:10])  # not even a header
    with pytest.raises(Exception, match="no readable header"):
        read_header_footer(path)


def test_load_summarises_evaluations_and_keeps_only_joints(tmp_path: Path) -> None:
    _write(tmp_path / "a", "ev", EpisodeSource.EVALUATION, round=1, training_seed=3)
    _write(tmp_path / "a", "co", EpisodeSource.COLLECTION, round=1)
    _write(tmp_path / "b", "co", EpisodeSource.COLLECTION, round=1)  # the same id again
    loaded = load_episodes([tmp_path / "a", tmp_path / "b"], "robot0_joint_pos")
    assert [e.header.episode_id for e in loaded.episodes] == ["co"]
    assert set(loaded.episodes[0].observation) == {"robot0_joint_pos"}  # the camera is dropped
    [evaluation] = loaded.evaluations
    assert (evaluation.success, evaluation.highest_subtask, evaluation.round, evaluation.training_seed) == (
        True,
        2,
        1,
        3,
    )
    assert evaluation.n_ticks == 40
    analysis = analyze_episodes(loaded.episodes, loaded.evaluations)
    assert {e.source for e in analysis.results.episodes} == {"collection", "evaluation"}
    assert analysis.example is not None and analysis.example.header.episode_id == "co"
    assert any("no demonstrations" in w for w in analysis.warnings)
    assert np.isnan(analysis.results.collections()[0].state_distance_mean)


def test_load_refuses_a_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(AnalysisError, match="not a folder"):
        load_episodes([tmp_path / "missing"], "robot0_joint_pos")


def test_the_analysis_imports_neither_torch_nor_matplotlib() -> None:
    import subprocess
    import sys

    code = (
        "import sys, server.analysis, server.cli.experiment; "
        "print(sorted({'torch', 'matplotlib'} & set(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert out.stdout.strip() == "[]"
