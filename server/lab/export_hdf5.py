"""Export the lab's episodes to a robomimic HDF5 file (the format: ``server.interop.robomimic_hdf5``).

Only episodes worth training on are exported: complete or interrupted (data up to the last
flush), never discarded or still running, with at least one tick, and (unless asked) no
evaluation rollouts. The file is written to a temporary name and renamed, so a reader never
sees half a file.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from server.core.episode_format import Episode, EpisodeSource
from server.core.episode_reader import read_episode
from server.interop import robomimic_hdf5
from server.interop.robomimic_hdf5 import EpisodeLabels, RobomimicExportError
from server.lab.db import Conflict, EpisodeRow, EpisodeStatus

__all__ = ["EXPORTED_STATUSES", "EpisodeLabels", "ExportError", "export_episode_rows", "export_episodes"]

EXPORTED_STATUSES = (
    EpisodeStatus.COMPLETE,
    EpisodeStatus.INTERRUPTED,
    EpisodeStatus.FAILED,
)  # all kept ticks


class ExportError(Conflict):
    """Nothing to export, or an episode file that cannot be read."""


def export_episode_rows(
    rows: Iterable[EpisodeRow], out_path: Path, attrs: dict[str, Any], *, include_evaluation: bool = False
) -> int:
    """Export the exportable episodes among ``rows``; return how many were written.

    Evaluation rollouts are left out unless ``include_evaluation`` (they are not training data).
    """
    selected: list[tuple[Episode, EpisodeLabels]] = []
    for row in rows:
        if row.status not in EXPORTED_STATUSES or row.path is None:
            continue
        if row.source == EpisodeSource.EVALUATION.value and not include_evaluation:
            continue
        path = Path(row.path)
        if not path.is_file():
            raise ExportError(f"episode {row.id}: file {path} is missing")
        episode = read_episode(path)
        if episode.n_ticks == 0:
            continue
        labels = EpisodeLabels(row.success, row.highest_subtask, row.status.value, row.round_id)
        selected.append((episode, labels))
    if not selected:
        raise ExportError("no complete or interrupted episodes with ticks to export")
    export_episodes(selected, out_path, attrs)
    return len(selected)


def export_episodes(
    episodes: Sequence[tuple[Episode, EpisodeLabels]], out_path: Path, attrs: dict[str, Any]
) -> None:
    """Write ``episodes`` (in order, as demo_0, demo_1, ...) to ``out_path``."""
    try:
        robomimic_hdf5.export_episodes(episodes, out_path, attrs)
    except RobomimicExportError as exc:
        raise ExportError(str(exc)) from exc
