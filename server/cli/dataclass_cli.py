"""Flags made from the config dataclasses with tyro: the glue the server's subcommands share.

:func:`parse` is ``tyro.cli`` with this project's conventions: enum choices are the values a
station file uses (``blended``, not ``BLENDED``); only a dataclass's ``init`` fields become
flags (``DofGroups``' derived arrays are recomputed by its ``__post_init__``, never copied from
a default); and the fields in :data:`NOT_FLAGS` stay off the command line. The help of each
flag is its field's docstring (or trailing comment), each default the dataclass's or the
``default`` instance's (a station file's, a profile's): written once.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Sequence
from typing import Annotated, Any, Final, TypeVar

import tyro
from tyro.constructors import ConstructorRegistry, StructConstructorSpec, StructTypeInfo

T = TypeVar("T")

# "Class.field" kept off the command line, and why (a station file may still say so).
NOT_FLAGS: Final[dict[str, str]] = {
    "ServerSettings.staff_token": "a secret: BLENDAGGER_STAFF_TOKEN or <var_dir>/staff_token",
    "XArmConfig.api_factory": "a test hook (adapter xarm_fake uses the SDK fake)",
    "MujocoConfig.env_kwargs": "free-form robosuite arguments: a station file's [mujoco.env_kwargs]",
    "StationSetup.cameras": "a list of tables: a station file's [[cameras]]",
    "ExperimentConfig.methods": "set by experiment's --methods (names)",
    "ExperimentConfig.profile": "set by experiment's --profile",
}
MARKERS: Final = (tyro.conf.EnumChoicesFromValues,)

REGISTRY: Final = ConstructorRegistry()
_resolving: list[type] = []  # the rule asks the default rules while this is non-empty


@REGISTRY.struct_rule
def _init_fields_only(info: StructTypeInfo) -> Any:
    """tyro's dataclass rule, without ``init=False`` fields and without :data:`NOT_FLAGS`."""
    if _resolving or not (dataclasses.is_dataclass(info.type) and isinstance(info.type, type)):
        return None
    _resolving.append(info.type)
    try:
        spec = ConstructorRegistry.get_struct_spec(info)
    finally:
        _resolving.pop()
    if not isinstance(spec, StructConstructorSpec):
        return spec
    init = {f.name for f in dataclasses.fields(info.type) if f.init}
    name = info.type.__name__
    fields = tuple(
        dataclasses.replace(f, type=Annotated[f.type, tyro.conf.Suppress])  # type: ignore[arg-type]
        if f"{name}.{f.name}" in NOT_FLAGS
        else f
        for f in spec.fields
        if f.name in init
    )
    return StructConstructorSpec(instantiate=info.type, fields=fields)


def parse(
    cls: type[T], argv: Sequence[str], prog: str, default: T | None = None, description: str | None = None
) -> T:
    """``cls`` from ``argv``; ``--help`` prints the dataclass docstrings and exits (SystemExit)."""
    parsed = tyro.cli(
        cls,
        args=list(argv),
        prog=prog,
        description=description,
        default=default,
        registry=REGISTRY,
        config=MARKERS,
    )
    return typing.cast(T, parsed)  # not None: tyro returns an instance of cls


def flag_value(argv: Sequence[str], flag: str) -> str | None:
    """The value of ``flag`` in ``argv`` (``--flag V`` or ``--flag=V``; the last one wins), read
    before the full parse when it selects the defaults (a station file, a profile)."""
    value: str | None = None
    for i, arg in enumerate(argv):
        if arg == flag and i + 1 < len(argv):
            value = argv[i + 1]
        elif arg.startswith(flag + "="):
            value = arg.split("=", 1)[1]
    return value
