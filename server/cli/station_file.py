"""A station file (TOML) read into :class:`~server.cli.station_setup.StationSetup`.

The file's layout is the dataclass's: top-level keys are ``StationSetup``'s own fields plus the
fields of the flattened ``StationConfig`` and ``ServerSettings`` (``mode``, ``recorder_dir``,
``port``, ``scene_view``); tables are the nested configs (``[loop]``, ``[arbitration.groups]``,
``[worker]``, ``[mujoco]``). Keys the dataclasses do not have, values of the wrong type and
values their ``__post_init__`` refuses all raise one :class:`StationFileError` whose message is
one line, ``FILE: dotted.key: reason``, before anything starts. Validation is the dataclasses'
own: a ``ValueError`` from a constructor is caught and given the key it is about. Relative paths
are relative to the working directory, as on the command line. See ``examples/stations/``.
"""

from __future__ import annotations

import dataclasses
import enum
import re
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Final

from server.cli.station_setup import FLATTENED_FIELDS, StationSetup, StationSetupError, checked

# Fields a station file may not set, and why.
REFUSED_KEYS: Final[dict[str, str]] = {
    "staff_token": "a secret is not kept in a station file: set BLENDAGGER_STAFF_TOKEN or let the "
    "server create <var_dir>/staff_token",
    "api_key": "a secret is not kept in a station file: use worker.api_key_env or worker.api_key_file",
    "api_factory": "a test hook, not a setting (adapter = 'xarm_fake' runs the xArm adapter on the SDK fake)",
}


class StationFileError(ValueError):
    """A station file that cannot be used; ``str()`` is one line: ``FILE: key: reason``."""


def load_station_file(path: Path) -> StationSetup:
    """The checked station setup ``path`` describes (see :func:`station_setup.checked`)."""
    try:
        return checked(read_station_file(path))
    except StationSetupError as exc:
        raise StationFileError(f"{path}: {exc}") from None


def read_station_file(path: Path) -> StationSetup:
    """The setup ``path`` describes, each value validated, before the cross-key checks of
    :func:`station_setup.checked` (which ``serve`` runs once flags are applied)."""
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise StationFileError(f"{path}: cannot be read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise StationFileError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise StationFileError(f"{path}: not UTF-8 text") from None
    try:
        return setup_from_table(table)
    except StationSetupError as exc:
        raise StationFileError(f"{path}: {exc}") from None


def setup_from_table(table: Mapping[str, Any]) -> StationSetup:
    """A :class:`StationSetup` from a parsed station file, or :class:`StationSetupError`."""
    setup: StationSetup = build(StationSetup, table, "", FLATTENED_FIELDS)
    return setup


def build(
    cls: type[Any], table: Mapping[str, Any], prefix: str, flattened: frozenset[str] = frozenset()
) -> Any:
    """An instance of dataclass ``cls`` from ``table``; keys of errors start with ``prefix``.

    The nested dataclasses named in ``flattened`` read their fields from ``table`` itself.
    """
    hints = typing.get_type_hints(cls, include_extras=True)
    own = [f for f in dataclasses.fields(cls) if f.init]
    owner: dict[str, str | None] = {f.name: None for f in own if f.name not in flattened}
    for f in own:
        if f.name in flattened:
            owner.update({g.name: f.name for g in dataclasses.fields(_unwrap(hints[f.name])) if g.init})
    for key in table:
        if key in REFUSED_KEYS:
            raise StationSetupError(prefix + key, REFUSED_KEYS[key])
        if key not in owner:
            valid = ", ".join(sorted(k for k in owner if k not in REFUSED_KEYS))
            raise StationSetupError(prefix + key, f"unknown key; valid here: {valid}")
    kwargs: dict[str, Any] = {}
    for f in own:
        if f.name in flattened:
            sub = {k: v for k, v in table.items() if owner.get(k) == f.name}
            kwargs[f.name] = build(_unwrap(hints[f.name]), sub, prefix)
        elif f.name in table:
            kwargs[f.name] = convert(hints[f.name], table[f.name], prefix + f.name)
    try:
        return cls(**kwargs)
    except ValueError as exc:
        key, reason = _attribute(str(exc), [k for k in table if owner.get(k) is None], prefix)
        raise StationSetupError(key, reason) from None


def convert(hint: Any, value: Any, key: str) -> Any:  # noqa: PLR0911, PLR0912 - one case per type
    """``value`` (as TOML parsed it) as an instance of ``hint``, or :class:`StationSetupError`."""
    hint = _unwrap(hint)
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:
            return convert(options[0], value, key)
        raise StationSetupError(key, f"unsupported type {hint}")  # no such field in the setup
    if origin is typing.Literal:
        if value not in args:
            raise StationSetupError(key, f"must be one of {', '.join(map(repr, args))}; got {value!r}")
        return value
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if not isinstance(value, dict):
            raise StationSetupError(key, f"must be a table, got {_describe(value)}")
        return build(hint, value, key + ".")
    if origin is tuple:
        if not isinstance(value, list):
            raise StationSetupError(key, f"must be an array, got {_describe(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(convert(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise StationSetupError(key, f"must hold {len(args)} values, got {len(value)}")
        return tuple(convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin is dict:
        if not isinstance(value, dict):
            raise StationSetupError(key, f"must be a table, got {_describe(value)}")
        return dict(value)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        values = [m.value for m in hint]
        if value not in values:
            raise StationSetupError(key, f"must be one of {', '.join(map(repr, values))}; got {value!r}")
        return hint(value)
    if hint is bool:
        if not isinstance(value, bool):
            raise StationSetupError(key, f"must be true or false, got {_describe(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise StationSetupError(key, f"must be an integer, got {_describe(value)}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise StationSetupError(key, f"must be a number, got {_describe(value)}")
        return float(value)
    if hint is str or hint is Path:
        if not isinstance(value, str):
            raise StationSetupError(key, f"must be a string, got {_describe(value)}")
        return hint(value)
    raise StationSetupError(key, f"cannot be set in a station file (type {hint})")


def _unwrap(hint: Any) -> Any:
    """``X`` for ``Annotated[X, ...]``."""
    return typing.get_args(hint)[0] if typing.get_origin(hint) is typing.Annotated else hint


def _describe(value: Any) -> str:
    kind = {str: "a string", bool: "a boolean", int: "an integer", float: "a number"}.get(type(value))
    if kind is None:
        kind = "an array" if isinstance(value, list) else "a table" if isinstance(value, dict) else "a value"
    return f"{value!r} ({kind})" if not isinstance(value, dict | list) else kind


def _attribute(message: str, given: list[str], prefix: str) -> tuple[str, str]:
    """Which of the ``given`` keys a constructor's ``ValueError`` is about, and the reason.

    A message that starts with a key's name ("control_rate_hz must be ...") is about that key;
    else one that names a key as a word; else, with one key given, that key; else the table.
    """
    for name in sorted(given, key=len, reverse=True):
        if message.startswith(name + " "):
            return prefix + name, message[len(name) + 1 :]
    for name in sorted(given, key=len, reverse=True):
        if re.search(rf"\b{re.escape(name)}\b", message):
            return prefix + name, message
    if len(given) == 1:
        return prefix + given[0], message
    return prefix.rstrip("."), message
