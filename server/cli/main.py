"""The ``blendagger`` console script.

Each package contributes its subcommands through a ``register(subparsers)`` function in its
``cli`` module; those modules import heavy dependencies (torch, robosuite, FastAPI) only inside
the command handlers, so ``blendagger --help`` stays fast and torch-free.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

import server

# Modules that add subcommands; a module that does not exist yet is skipped.
_REGISTRARS = (
    "server.cli.commands",  # up, serve, ...
    "policy_worker.cli",  # worker, train, ...
    "robot_adapters.cli",  # demos, ...
    "server.cli.experiment",  # experiment, analyze
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="blendagger",
        description="BlenDAgger: blended shared-control teleoperation and DAgger fine-tuning.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    version = sub.add_parser("version", help="print the version")
    version.set_defaults(handler=lambda _args: print(f"blendagger {server.__version__}") or 0)
    for name in _REGISTRARS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 0
    result = handler(args)
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
