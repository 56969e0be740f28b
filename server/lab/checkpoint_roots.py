"""Checkpoint paths confined to the configured roots (``LabConfig.checkpoint_root_dirs``).

Every checkpoint path the lab hands on (registered over REST, evaluated, fine-tuned from, hot-loaded
into the worker) goes through :func:`confine_checkpoint_path`: a relative path is taken relative to
the first root, never to the server's working directory; symlinks and ``..`` are resolved first;
the result must lie under one of the roots. Jobs and the worker receive the resolved absolute path.
The path need not exist yet (the worker may run on another machine). The rule itself is
``server.core.checkpoint_paths``, shared with the worker.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from server.core.checkpoint_paths import CheckpointPathRefused as PathOutsideRoots
from server.core.checkpoint_paths import confine_to_roots
from server.lab.db import LabError


class CheckpointPathRefused(LabError):
    """A checkpoint path outside every checkpoint root, or not a usable path at all."""


def confine_checkpoint_path(path: str | os.PathLike[str], roots: Sequence[Path]) -> Path:
    """The absolute, symlink-resolved ``path``, if it lies under one of ``roots``.

    Raises :class:`CheckpointPathRefused` naming the resolved path and the roots otherwise.
    """
    try:
        return confine_to_roots(path, roots)
    except PathOutsideRoots as exc:
        raise CheckpointPathRefused(f"{exc} (LabConfig.checkpoint_roots)") from exc
