"""Settings that may come from a file named by ``<NAME>_FILE`` (container secrets).

Docker and podman mount a secret as a file (``/run/secrets/<name>``), and the usual convention
(the official postgres image's ``POSTGRES_PASSWORD_FILE``) is that ``<NAME>_FILE`` names the file
holding what ``<NAME>`` would hold. ``BLENDAGGER_STAFF_TOKEN`` and ``BLENDAGGER_DB_URL`` follow it:
``<NAME>`` wins when both are set; an unreadable or empty file is an error naming the variable,
never a silent fallback to a generated token or to SQLite.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path


class SecretFileError(ValueError):
    """``<NAME>_FILE`` names a file that cannot be read or is empty."""


def env_or_file(name: str, environ: Mapping[str, str] = os.environ) -> str:
    """``$NAME`` stripped, else the stripped contents of the file ``$NAME_FILE``, else ``""``."""
    value = environ.get(name, "").strip()
    if value:
        return value
    file_name = environ.get(f"{name}_FILE", "").strip()
    if not file_name:
        return ""
    try:
        text = Path(file_name).read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise SecretFileError(f"{name}_FILE={file_name}: cannot read it ({exc})") from exc
    if not text:
        raise SecretFileError(f"{name}_FILE={file_name}: the file is empty")
    return text
