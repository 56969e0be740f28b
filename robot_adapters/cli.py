"""``blendagger demos``: record scripted base demonstrations (heavy imports inside the handler)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "demos",
        help="record successful scripted-expert demonstrations in the episode format",
        description="Record base demonstrations with the scripted expert; failed attempts are discarded.",
    )
    parser.add_argument("--task", required=True, help="lift | pick_place_can | door | cupboard_stowing")
    parser.add_argument("--episodes", type=int, required=True, help="successful episodes to keep")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--seed", type=int, default=0, help="first seed (attempts use seed, seed+1, ...)")
    parser.add_argument("--robots", default="Panda", help="robosuite robot name (Panda, XArm7, ...)")
    parser.add_argument("--max-attempts", type=int, default=None)
    parser.set_defaults(handler=_demos)


def _demos(args: argparse.Namespace) -> int:
    from robot_adapters.demos import DemoError, record_demos

    try:
        paths = record_demos(
            args.task,
            args.episodes,
            args.out,
            seed=args.seed,
            robots=args.robots,
            max_attempts=args.max_attempts,
        )
    except DemoError as exc:
        print(f"error: {exc}")
        return 1
    for path in paths:
        print(path)
    print(f"recorded {len(paths)} successful demonstrations of {args.task} in {args.out}")
    return 0
