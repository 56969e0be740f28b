"""The CLI is made from the config dataclasses: every field of every config a subcommand takes is
a flag in that subcommand's help, with its docstring as help; ``blendagger --help`` is torch-free."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from tyro import _docstrings

from policy_worker.config import TrainConfig
from robot_adapters.cli import DemosCommand
from server.cli.dataclass_cli import NOT_FLAGS
from server.cli.experiment import AnalyzeCommand, ExperimentCommand
from server.cli.main import SUBCOMMANDS, main
from server.cli.serve_args import ServeCommand, UpCommand

ROOT = Path(__file__).resolve().parents[2]
XARM_STATION = str(ROOT / "examples/stations/xarm_fake.toml")  # its [xarm] table makes --xarm.* flags


def _worker_command() -> type:
    pytest.importorskip("torch")
    from policy_worker.worker_command import WorkerCommand

    return WorkerCommand


# subcommand, extra argv before --help, the dataclass its flags are made from
COMMANDS: list[tuple[str, list[str], Any]] = [
    ("serve", ["--station", XARM_STATION], ServeCommand),
    ("up", ["--station", XARM_STATION], UpCommand),
    ("train", [], TrainConfig),
    ("worker", [], _worker_command),
    ("demos", [], DemosCommand),
    ("experiment", [], ExperimentCommand),
    ("analyze", [], AnalyzeCommand),
]


def _dashed(name: str) -> str:
    return name.replace("_", "-")


def _arg_name(hint: Any) -> str | None:
    """The name a ``tyro.conf.arg(name=...)`` in ``Annotated`` gives (``""``: flattened)."""
    if typing.get_origin(hint) is typing.Annotated:
        for meta in typing.get_args(hint)[1:]:
            name = getattr(meta, "name", None)
            if isinstance(name, str):
                return name
    return None


def _nested(hint: Any) -> type | None:
    """The dataclass of ``X``, ``Annotated[X, ...]`` or ``X | None``, else None."""
    if typing.get_origin(hint) is typing.Annotated:
        hint = typing.get_args(hint)[0]
    candidates = [a for a in typing.get_args(hint) if a is not type(None)] or [hint]
    if len(candidates) == 1 and dataclasses.is_dataclass(candidates[0]) and isinstance(candidates[0], type):
        return candidates[0]
    return None


def config_fields(cls: type, prefix: str = "") -> Iterator[tuple[type, str, str]]:
    """(dataclass, field, expected flag) for every settable field under ``cls``, recursively."""
    hints = typing.get_type_hints(cls, include_extras=True)
    for f in dataclasses.fields(cls):
        if not f.init or f"{cls.__name__}.{f.name}" in NOT_FLAGS:
            continue
        name = _arg_name(hints[f.name])
        nested = _nested(hints[f.name])
        if nested is not None:
            sub = prefix if name == "" else f"{prefix}{_dashed(name or f.name)}."
            yield from config_fields(nested, sub)
        else:
            yield cls, f.name, f"--{prefix}{_dashed(name or f.name)}"


def _help(capsys: pytest.CaptureFixture[str], command: str, argv: list[str]) -> str:
    assert main([command, *argv, "--help"]) == 0
    return capsys.readouterr().out


@pytest.mark.parametrize(("command", "argv", "cls"), COMMANDS, ids=[c[0] for c in COMMANDS])
def test_every_config_field_is_a_flag_of_its_subcommand(
    command: str,
    argv: list[str],
    cls: Any,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("COLUMNS", "300")  # no wrapping inside a flag's name
    root = cls() if not isinstance(cls, type) else cls
    text = _help(capsys, command, argv)
    fields = list(config_fields(root))
    assert len(fields) > 5
    missing = [
        f"{owner.__name__}.{name} ({flag})"
        for owner, name, flag in fields
        if not re.search(re.escape(flag) + r"(?=[\s,.]|$)", text)
    ]
    assert not missing, f"blendagger {command} --help lacks: {missing}"


def test_the_walk_sees_the_nested_configs(capsys: pytest.CaptureFixture[str]) -> None:
    flags = {flag for _, _, flag in config_fields(ServeCommand)}
    expected = {"--station", "--mode", "--port", "--loop.control-rate-hz", "--broker.request-timeout-s"}
    expected |= {"--operator.deadman-s", "--arbitration.beta", "--arbitration.groups.indices", "--worker.url"}
    expected |= {"--mujoco.task", "--fake.max-linear-m-s", "--xarm.ip", "--scene-view"}
    assert expected <= flags
    assert "--staff-token" not in flags and "--arbitration.groups.group-of" not in flags
    train = {flag for _, _, flag in config_fields(TrainConfig)}
    assert {"--data-dirs", "--model.horizon", "--knn.k", "--base-checkpoint"} <= train
    # The walk would notice a missing flag: the default station has no [xarm] table.
    text = _help(capsys, "serve", [])
    assert "--xarm.ip" not in text and "--mujoco.task" in text


def _all_configs() -> set[type]:
    found: set[type] = set()

    def visit(cls: type) -> None:
        if cls in found:
            return
        found.add(cls)
        hints = typing.get_type_hints(cls, include_extras=True)
        for f in dataclasses.fields(cls):
            nested = _nested(hints[f.name])
            if nested is not None:
                visit(nested)

    for _, _, cls in COMMANDS:
        if isinstance(cls, type):
            visit(cls)
    return found


def test_every_field_has_a_docstring_or_comment() -> None:
    """The help of a flag is its field's docstring (or trailing comment): none may be empty."""
    undocumented = [
        f"{cls.__module__}.{cls.__name__}.{f.name}"
        for cls in sorted(_all_configs(), key=lambda c: c.__name__)
        for f in dataclasses.fields(cls)
        if f.init and not _docstrings.get_field_docstring(cls, f.name, ())
    ]
    assert not undocumented


def test_top_level_help_lists_the_subcommands_fast_and_torch_free() -> None:
    code = (
        "import sys, time; t = time.perf_counter(); from server.cli.main import main; main(['--help']);"
        "print(time.perf_counter() - t); print(' '.join(sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    lines = out.splitlines()
    for name in SUBCOMMANDS:
        assert any(line.startswith(f"  {name} ") for line in lines), name
    modules = set(lines[-1].split())
    assert not modules & {"torch", "fastapi", "numba", "scipy", "robosuite", "tyro"}  # fast: ~10 ms
    assert float(lines[-2]) > 0  # the time is printed (a figure, not a threshold: no timed tests)


def test_unknown_subcommand_and_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fly"]) == 2
    assert "unknown command 'fly'" in capsys.readouterr().err
    assert main(["version"]) == 0 and capsys.readouterr().out.startswith("blendagger ")
    names = {"up", "serve", "worker", "train", "demos", "experiment", "analyze", "stations", "version"}
    names |= {"export-lerobot", "import-lerobot", "export-robomimic", "import-robomimic"}  # interop
    names |= {"replay", "operator-fit", "study-sim", "analyze-study"}
    assert set(SUBCOMMANDS) == names
