"""Which episodes of a set of folders go into a robomimic export (the lab selects by its database).

Kept: episodes of the chosen sources with at least one tick, complete or interrupted (a crash keeps
every tick before it); left out: discarded ones (footer reason "discarded").
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from server.core.episode_format import Episode, EpisodeSource
from server.core.episode_reader import iter_episodes
from server.interop.robomimic_hdf5 import EpisodeLabels, RobomimicExportError, SplitConfig, export_episodes

DISCARDED = "discarded"


def episodes_to_export(
    directories: Sequence[Path], sources: Sequence[EpisodeSource]
) -> list[tuple[Episode, EpisodeLabels]]:
    """The exportable episodes under ``directories`` (path order), labelled from their footers."""
    if not directories:
        raise RobomimicExportError("name at least one episode folder")
    selected: list[tuple[Episode, EpisodeLabels]] = []
    for directory in directories:
        if not Path(directory).is_dir():
            raise RobomimicExportError(f"episode folder {directory} does not exist")
        for episode in iter_episodes(Path(directory)):
            footer = episode.footer
            if episode.header.source not in sources or episode.n_ticks == 0:
                continue
            if footer is not None and footer.reason == DISCARDED:
                continue
            status = "interrupted" if footer is None else "complete"
            selected.append((episode, EpisodeLabels(status=status)))
    if not selected:
        wanted = ", ".join(s.value for s in sources)
        raise RobomimicExportError(
            f"no {wanted} episodes with ticks under {', '.join(map(str, directories))}"
        )
    return selected


def select_episodes(
    directories: Sequence[Path], sources: Sequence[EpisodeSource], out_path: Path, split: SplitConfig
) -> int:
    """Export the episodes :func:`episodes_to_export` keeps to ``out_path``; return how many."""
    selected = episodes_to_export(directories, sources)
    export_episodes(selected, out_path, {}, split)
    return len(selected)
