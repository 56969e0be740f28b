"""The flags of ``blendagger serve`` and ``blendagger up``: a station setup, from a file and flags.

Precedence: dataclass default < station file (``--station FILE``) < flag. Without a file the
base is :data:`~server.cli.station_setup.DEFAULT_STATION`. The file is read first (its values
become the defaults tyro shows and the flags override), then the merged setup is checked; any
refusal is one line naming the file (or the command) and the key.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, TypeVar

import tyro

from server.cli.dataclass_cli import flag_value, parse
from server.cli.station_file import StationFileError, read_station_file
from server.cli.station_setup import DEFAULT_STATION, StationSetup, StationSetupError, checked

_FLAT = tyro.conf.arg(name="")


@dataclass(frozen=True)
class ServeCommand:
    """Start the teleoperation server alone: the station, the page, the REST API and the 3D view.
    Its policy is a running worker (policy = worker, worker.url) or the adapter's scripted expert."""

    station_file: Annotated[Path | None, tyro.conf.arg(name="station")] = None
    """station file (TOML, see examples/stations/): its values replace the defaults, flags override it"""
    setup: Annotated[StationSetup, _FLAT] = field(default_factory=StationSetup)
    """the station"""


@dataclass(frozen=True)
class UpCommand:
    """Start everything: on first run record scripted demos and train the default cpu-small policy
    (cached in var/), then the policy worker as a separate process, then the server."""

    station_file: Annotated[Path | None, tyro.conf.arg(name="station")] = None
    """station file (TOML, see examples/stations/): its values replace the defaults, flags override it"""
    setup: Annotated[StationSetup, _FLAT] = field(default_factory=StationSetup)
    """the station (worker.url is the worker up starts)"""
    demos: int = 20
    """scripted demonstrations the default policy is trained on (first run)"""
    checkpoint: Path | None = None
    """serve this checkpoint instead of the default one"""
    worker_port: int = 8765
    """port of the policy worker up starts (on 127.0.0.1)"""
    train_steps: int | None = None
    """training steps of the default policy (None: the preset's)"""

    def __post_init__(self) -> None:
        if self.demos < 1:
            raise ValueError(f"demos must be >= 1, got {self.demos}")
        if not 0 < self.worker_port < 65536:
            raise ValueError(f"worker_port must be in [1, 65535], got {self.worker_port}")
        if self.train_steps is not None and self.train_steps < 1:
            raise ValueError(f"train_steps must be >= 1, got {self.train_steps}")

    @property
    def worker_url(self) -> str:
        return f"ws://127.0.0.1:{self.worker_port}"


C = TypeVar("C", ServeCommand, UpCommand)


def parse_station_command(cls: type[C], argv: Sequence[str], prog: str) -> C:
    """The checked command, or :class:`StationFileError` whose message is one line naming the
    file (or, without one, the command) and the key. ``up`` serves the worker it starts, so its
    ``worker.url`` is that worker's.
    """
    value = flag_value(argv, "--station")
    path = Path(value) if value else None
    base = read_station_file(path) if path is not None else DEFAULT_STATION
    command = parse(cls, argv, prog, default=cls(station_file=path, setup=base))
    setup = command.setup
    if isinstance(command, UpCommand) and setup.policy == "worker":
        setup = dataclasses.replace(setup, worker=dataclasses.replace(setup.worker, url=command.worker_url))
    try:
        return dataclasses.replace(command, setup=checked(setup))
    except StationSetupError as exc:
        raise StationFileError(f"{path or prog}: {exc}") from None
