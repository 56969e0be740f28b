"""What may go into an episode file: ids that are safe file names, seeds and metadata msgpack can hold.

Checked before anything reaches the disk (``EpisodeWriter`` and the station's ``start_episode``
call these), so a bad request is refused with :class:`EpisodeFormatError` naming the field and
the rule, instead of failing later inside the recorder. ``server.core.episode_format`` re-exports
:class:`EpisodeFormatError`; import it from there. Imports nothing but the standard library (the
lab's database module uses the limits; job subprocesses must start numpy themselves).
"""

from __future__ import annotations

import math
import operator
import re
from typing import Any, Final

EPISODE_ID_MAX_CHARS: Final = 100  # the lab's index keeps ids in a String(100) column
EPISODE_ID_PATTERN: Final = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
MAX_SEED: Final = 2**63 - 1  # seeds are in [0, MAX_SEED]: a msgpack integer numpy can seed with
MAX_METADATA_DEPTH: Final = 16  # nested lists/maps below the metadata map itself
MAX_METADATA_ITEMS: Final = 10_000
MAX_TEXT_CHARS: Final = 10_000  # one string in metadata
MAX_REASON_CHARS: Final = 64  # a footer reason (the lab's index keeps it in a String(64) column)
_MIN_INT: Final = -(2**63)
_MAX_INT: Final = 2**64 - 1
_ARRAY_KINDS: Final = "biuf"  # numpy arrays and scalars of bool, integer and float dtypes


class EpisodeFormatError(ValueError):
    """An episode file, tick or header value that does not follow the format."""


def validate_episode_id(episode_id: object) -> str:
    """An id is a file name: 1-100 of A-Z a-z 0-9 _ . -, not starting with "." or "-"."""
    if not isinstance(episode_id, str):
        raise EpisodeFormatError(f"episode_id must be a string, got {type(episode_id).__name__}")
    if not 1 <= len(episode_id) <= EPISODE_ID_MAX_CHARS:
        raise EpisodeFormatError(
            f"episode_id must have 1 to {EPISODE_ID_MAX_CHARS} characters, got {len(episode_id)}"
        )
    if EPISODE_ID_PATTERN.fullmatch(episode_id) is None:
        raise EpisodeFormatError(
            f"episode_id {episode_id[:40]!r} may use only A-Z a-z 0-9 _ . - and must not start with . or -"
        )
    return episode_id


def validate_seed(seed: object) -> int | None:
    """``None`` or an integer in [0, 2**63 - 1]."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not hasattr(seed, "__index__"):
        raise EpisodeFormatError(f"seed must be an integer or null, got {type(seed).__name__}")
    value = operator.index(seed)  # int or a numpy integer
    if not 0 <= value <= MAX_SEED:
        shown = str(value) if value.bit_length() <= 64 else f"an integer of {value.bit_length()} bits"
        raise EpisodeFormatError(f"seed must be in [0, 2**63 - 1], got {shown}")
    return value


def validate_text(value: object, name: str, max_chars: int = MAX_TEXT_CHARS) -> str:
    """A string of at most ``max_chars`` that UTF-8 can encode (no lone surrogates)."""
    if not isinstance(value, str):
        raise EpisodeFormatError(f"{name} must be a string, got {type(value).__name__}")
    if len(value) > max_chars:
        raise EpisodeFormatError(f"{name} has {len(value)} characters; at most {max_chars}")
    try:
        value.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise EpisodeFormatError(f"{name} is not valid unicode text: {exc.reason}") from None
    return value


def validate_reason(reason: object) -> str:
    """A footer reason: 1-64 printable characters ("stopped", "success", "timeout", ...)."""
    text = validate_text(reason, "reason", MAX_REASON_CHARS)
    if not text or not text.isprintable():
        raise EpisodeFormatError(f"reason must be 1 to {MAX_REASON_CHARS} printable characters")
    return text


def validate_metadata(metadata: object, name: str = "metadata") -> None:
    """A map with string keys whose values msgpack (and JSON) can represent.

    Allowed values: null, bool, integers in [-2**63, 2**64 - 1], finite floats, strings, bytes,
    numeric numpy arrays and scalars, and lists/maps of these nested at most
    ``MAX_METADATA_DEPTH`` deep, ``MAX_METADATA_ITEMS`` values in all.
    """
    if not isinstance(metadata, dict):
        raise EpisodeFormatError(f"{name} must be a map, got {type(metadata).__name__}")
    stack: list[tuple[str, Any, int]] = [(name, metadata, 0)]
    n_items = 0
    while stack:
        where, value, depth = stack.pop()
        n_items += 1
        if n_items > MAX_METADATA_ITEMS:
            raise EpisodeFormatError(f"{name} holds more than {MAX_METADATA_ITEMS} values")
        if isinstance(value, dict | list | tuple):
            if depth > MAX_METADATA_DEPTH:
                raise EpisodeFormatError(f"{where} is nested deeper than {MAX_METADATA_DEPTH} levels")
            if isinstance(value, dict):
                for key, item in value.items():
                    if not isinstance(key, str):
                        raise EpisodeFormatError(f"{where} has a key of type {type(key).__name__}")
                    validate_text(key, f"a key of {where}", 200)
                    stack.append((f"{where}.{key[:40]}", item, depth + 1))
            else:
                stack.extend((f"{where}[{i}]", item, depth + 1) for i, item in enumerate(value))
            continue
        _check_scalar(value, where)


def _check_scalar(value: object, where: str) -> None:
    if value is None or isinstance(value, bool | bytes):
        return
    if isinstance(value, int):
        if not _MIN_INT <= value <= _MAX_INT:
            raise EpisodeFormatError(
                f"{where} is an integer of {value.bit_length()} bits, outside [-2**63, 2**64 - 1]"
            )
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise EpisodeFormatError(f"{where} is {value}; only finite numbers are allowed")
        return
    if isinstance(value, str):
        validate_text(value, where)
        return
    array: Any = value
    dtype = getattr(array, "dtype", None)
    if dtype is not None and type(array).__module__ == "numpy":  # an ndarray or a numpy scalar
        if dtype.kind not in _ARRAY_KINDS:
            raise EpisodeFormatError(f"{where} has dtype {dtype}; allowed: bool, int, float")
        if dtype.kind == "f" and not all(math.isfinite(x) for x in array.ravel().tolist()):
            raise EpisodeFormatError(f"{where} contains NaN or inf")
        return
    raise EpisodeFormatError(
        f"{where} is a {type(value).__name__}; allowed: null, bool, int, float, str, bytes, list, map"
    )
