"""``blendagger export-lerobot`` and ``blendagger import-lerobot``: LeRobot datasets.

``export-lerobot --episode-dirs DIR [DIR ...] --output-root ROOT`` writes the episodes as a LeRobot
dataset through LeRobot's own writer (``server.interop.lerobot_export``); ``import-lerobot
--dataset-root ROOT --output-dir DIR`` writes one ``.episode`` (source demo) per LeRobot episode,
for ``blendagger train --data-dirs DIR`` (``server.interop.lerobot_import``). The flags are the
fields of ``LeRobotExportConfig`` / ``LeRobotImportConfig``. Both need the ``lerobot`` extra
(docs/interop.md); ``--help`` imports neither LeRobot nor torch.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from server.cli.dataclass_cli import parse
from server.core.episode_format import EpisodeFormatError
from server.interop.lerobot_export import LeRobotExportConfig, LeRobotExportError
from server.interop.lerobot_import import LeRobotImportConfig, LeRobotImportError


def export_lerobot_main(argv: Sequence[str]) -> int:
    prog = "blendagger export-lerobot"
    try:
        config = parse(LeRobotExportConfig, argv, prog, description=__doc__)
    except LeRobotExportError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    from policy_worker.lerobot_runtime import LeRobotMissing
    from server.interop.lerobot_export import export_lerobot

    try:
        summary = export_lerobot(config)
    except (LeRobotExportError, LeRobotMissing, EpisodeFormatError, OSError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    for line in summary.skipped:
        print(f"skipped {line}", file=sys.stderr)
    print(f"{summary.root}: {summary.n_episodes} episodes, {summary.n_frames} frames at {summary.fps} fps")
    return 0


def import_lerobot_main(argv: Sequence[str]) -> int:
    prog = "blendagger import-lerobot"
    config = parse(LeRobotImportConfig, argv, prog, description=__doc__)
    from policy_worker.lerobot_runtime import LeRobotMissing
    from server.interop.lerobot_import import import_lerobot_dataset

    try:
        summary = import_lerobot_dataset(config)
    except (LeRobotImportError, LeRobotMissing, EpisodeFormatError, OSError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    print(f"{config.output_dir}: {len(summary.paths)} demo episodes, {summary.n_frames} ticks")
    return 0
