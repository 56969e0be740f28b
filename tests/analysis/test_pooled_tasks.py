"""``blendagger analyze`` with episodes of two tasks: beside the per-task tables the report pools
the tasks with task as the random effect (the paper's "Experts" column)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from server.analysis.comparison import compare
from server.analysis.pipeline import analyze_folders
from server.core import episode_metadata as meta
from server.core.episode_format import EpisodeFooter, EpisodeSource
from tests.analysis.synthetic import arbitrated_columns, header, write_columns

TASKS = ("lift", "door")
METHODS = ("blendagger", "hg_dagger")
POOLED = "## All tasks pooled (task as the random effect)"


def _write(root: Path, tasks: tuple[str, ...]) -> None:
    footer = EpisodeFooter(n_ticks=0, ended_unix_s=0.0, reason="stopped")
    for task in tasks:
        for method in METHODS:
            for round_ in (1, 2):
                for seed in range(3):
                    spans = [(8 + seed, 20 + round_ + (task == "door")), (34, 40 + seed)]
                    cols = arbitrated_columns(50, spans, method, start=np.full(7, 0.01 * seed))
                    name = f"{task}-{method}-r{round_}-s{seed}"
                    head = header(
                        name,
                        EpisodeSource.COLLECTION,
                        method,
                        task=task,
                        seed=seed,
                        metadata=meta.provenance(round_index=round_, method=method),
                    )
                    write_columns(root / task / method, head, cols, footer)


@pytest.fixture(scope="module")
def two_tasks(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("two_tasks")
    _write(root, TASKS)
    return root


def test_two_tasks_get_a_pooled_table_with_task_random(two_tasks: Path, tmp_path: Path) -> None:
    written = analyze_folders(two_tasks, tmp_path / "report", block="participant")
    text = written.report.read_text()
    assert "## Task `door`" in text and "## Task `lift`" in text
    assert text.count(POOLED) == 1
    pooled_part = text.split(POOLED, 1)[1]
    assert "task random" in pooled_part

    results = written.analysis.results
    pooled = compare(results, "task", metrics=["discontinuity_start"])
    assert len(pooled) == 1 and pooled[0].n_a == 2 * len(TASKS) * 3  # both tasks' episodes
    assert math.isfinite(pooled[0].anova_bf10)
    per_task = compare(results.for_task("lift"), "task", metrics=["discontinuity_start"])
    assert per_task[0].n_a == pooled[0].n_a // 2
    row = next(
        line
        for line in pooled_part.splitlines()
        if line.startswith("| Action discontinuity, intervention start")
    )
    assert f"({pooled[0].n_a})" in row  # the pooled row counts the episodes of both tasks


def test_one_task_has_no_pooled_table(tmp_path: Path) -> None:
    _write(tmp_path / "episodes", ("lift",))
    written = analyze_folders(tmp_path / "episodes", tmp_path / "report")
    assert POOLED not in written.report.read_text()
