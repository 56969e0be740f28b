"""``blendagger demos``: record scripted base demonstrations (heavy imports inside the handler).

The flags are :class:`DemosCommand`'s fields, the simulation's being ``MujocoConfig``'s
(``--task``, ``--robots``, ``--seed``, ``--cameras``, ...), with their docstrings as help.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import tyro

from robot_adapters.mujoco_sim import MujocoConfig


@dataclass(frozen=True)
class DemosCommand:
    """Record successful scripted-expert demonstrations in the episode format (lift,
    pick_place_can, door, cupboard_stowing); failed attempts are discarded. Attempts use seeds
    seed, seed + 1, ..."""

    episodes: int
    """successful episodes to keep"""
    out: Path
    """output directory"""
    max_attempts: int | None = None
    """attempts before giving up (None: 2 * episodes + 5)"""
    sim: Annotated[MujocoConfig, tyro.conf.arg(name="")] = field(default_factory=MujocoConfig)
    """the simulation (its task, robot and first seed)"""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if self.max_attempts is not None and self.max_attempts < self.episodes:
            raise ValueError(f"max_attempts must be >= episodes, got {self.max_attempts}")


def parse_demos(argv: Sequence[str]) -> DemosCommand:
    return tyro.cli(
        DemosCommand, args=list(argv), prog="blendagger demos", config=(tyro.conf.EnumChoicesFromValues,)
    )


def demos_main(argv: Sequence[str]) -> int:
    return _demos(parse_demos(argv))


def _demos(command: DemosCommand) -> int:
    from robot_adapters.demos import DemoError, record_demos

    sim = command.sim
    try:
        paths = record_demos(
            sim.task,
            command.episodes,
            command.out,
            seed=sim.seed,
            robots=sim.robots,
            max_attempts=command.max_attempts,
            config=sim,
        )
    except DemoError as exc:
        print(f"error: {exc}")
        return 1
    for path in paths:
        print(path)
    print(f"recorded {len(paths)} successful demonstrations of {sim.task} in {command.out}")
    return 0
