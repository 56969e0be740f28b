"""Checkpoint paths confined to configured root folders: one rule for the worker and the lab.

A relative path is taken relative to the first root, never to the process's working directory;
symlinks and ``..`` are resolved first; the result must lie under one of the roots. The path need
not exist (the worker may run on another machine than the lab). ``policy_worker.checkpoint`` and
``server.lab.checkpoint_roots`` wrap :class:`CheckpointPathRefused` in their own error types.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

_SHOWN_CHARS = 200


class CheckpointPathRefused(ValueError):
    """A checkpoint path outside every root, or not a usable path at all."""


def confine_to_roots(path: str | os.PathLike[str], roots: Sequence[str | os.PathLike[str]]) -> Path:
    """The absolute, symlink-resolved ``path`` if it lies under one of ``roots``."""
    if not roots:
        raise CheckpointPathRefused("no checkpoint roots are configured: nothing can be loaded")
    text = os.fspath(path)
    shown = text[:_SHOWN_CHARS]
    if not text or "\x00" in text:
        raise CheckpointPathRefused(f"checkpoint path {shown!r} is empty or holds a NUL character")
    try:
        resolved_roots = [Path(root).resolve() for root in roots]
        candidate = Path(text)
        if not candidate.is_absolute():
            candidate = resolved_roots[0] / candidate
        resolved = candidate.resolve()
    except (OSError, RuntimeError, ValueError) as exc:  # a symlink loop, an unreadable component
        raise CheckpointPathRefused(f"checkpoint path {shown!r} cannot be resolved: {exc}") from exc
    if any(resolved.is_relative_to(root) for root in resolved_roots):
        return resolved
    listed = ", ".join(str(root) for root in resolved_roots)
    raise CheckpointPathRefused(
        f"checkpoint path {shown!r} resolves to {str(resolved)[:_SHOWN_CHARS]!r}, outside the checkpoint "
        f"roots ({listed}); put the checkpoint under one of them, or add its folder to the checkpoint roots"
    )
