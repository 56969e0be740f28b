"""``blendagger export-robomimic`` and ``blendagger import-robomimic``: robomimic HDF5 datasets.

``export-robomimic DIR [DIR ...] --out FILE.hdf5`` writes the episodes under the folders (demos
and collection episodes by default; never discarded ones) as one robomimic file
(``server.interop.robomimic_hdf5``), ``import-robomimic FILE.hdf5 --out DIR`` writes one
``.episode`` per demo of a robomimic file as base demonstrations for ``blendagger train
--data-dirs DIR`` (``server.interop.robomimic_import``). Neither imports torch or robomimic.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from server.cli.dataclass_cli import parse
from server.core.episode_format import EpisodeFormatError, EpisodeSource


@dataclass(frozen=True)
class ExportRobomimicCommand:
    """Export recorded episodes as a robomimic HDF5 dataset (env metadata, states, model_file,
    mask/train and mask/valid), readable by robomimic's SequenceDataset and EnvUtils."""

    episodes: Annotated[tuple[Path, ...], tyro.conf.Positional]
    """folders of recorded episodes (searched recursively)"""
    out: Path
    """the .hdf5 file to write (replaced atomically)"""
    sources: tuple[str, ...] = ("demo", "collection")
    """episode sources to export (demo, collection, evaluation)"""
    valid_ratio: float = 0.1
    """fraction of demos in mask/valid (at least one of two or more)"""
    split_seed: int = 0
    """seed of the train/valid split"""


@dataclass(frozen=True)
class ImportRobomimicCommand:
    """Import a robomimic HDF5 dataset as base demonstrations: one .episode file (source demo) per
    demo, for `blendagger train --data-dirs DIR`."""

    file: Annotated[Path, tyro.conf.Positional]
    """the robomimic .hdf5 file"""
    out: Path
    """folder for the episodes (created; existing episodes of the same names are never replaced)"""
    obs_keys: tuple[str, ...] | None = None
    """project observation keys to import (default: the MuJoCo adapter's low-dim keys)"""
    task: str | None = None
    """task of the episodes (default: from env_args, e.g. Lift -> lift)"""
    control_rate_hz: float | None = None
    """control rate of the demos [Hz] (default: env_args' control_freq)"""
    filter_key: str | None = None
    """import only the demos of this mask (e.g. train)"""


def export_robomimic_main(argv: Sequence[str]) -> int:
    command = parse(
        ExportRobomimicCommand,
        argv,
        prog="blendagger export-robomimic",
        description=ExportRobomimicCommand.__doc__,
    )
    from server.interop.robomimic_hdf5 import RobomimicExportError, SplitConfig
    from server.interop.robomimic_select import select_episodes

    try:
        sources = tuple(EpisodeSource(s) for s in command.sources)
    except ValueError:
        valid = ", ".join(s.value for s in EpisodeSource)
        print(f"blendagger export-robomimic: --sources takes {valid}; got {command.sources}", file=sys.stderr)
        return 2
    try:
        split = SplitConfig(command.valid_ratio, command.split_seed)
        n = select_episodes(command.episodes, sources, command.out, split)
    except (RobomimicExportError, EpisodeFormatError, ValueError, OSError) as exc:
        print(f"blendagger export-robomimic: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {n} episodes to {command.out}")
    return 0


def import_robomimic_main(argv: Sequence[str]) -> int:
    command = parse(
        ImportRobomimicCommand,
        argv,
        prog="blendagger import-robomimic",
        description=ImportRobomimicCommand.__doc__,
    )
    from server.interop.robomimic_import import ImportConfig, RobomimicImportError, import_robomimic

    try:
        config = ImportConfig(
            task=command.task, control_rate_hz=command.control_rate_hz, filter_key=command.filter_key
        )
        if command.obs_keys is not None:
            config = ImportConfig(command.obs_keys, command.task, command.control_rate_hz, command.filter_key)
        paths = import_robomimic(command.file, command.out, config)
    except (RobomimicImportError, EpisodeFormatError, ValueError, OSError) as exc:
        print(f"blendagger import-robomimic: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {len(paths)} demonstration episodes to {command.out}")
    return 0
