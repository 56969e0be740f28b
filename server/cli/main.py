"""The ``blendagger`` console script: a thin dispatcher over the subcommands.

Each subcommand's flags are its config dataclasses (tyro, see ``server.cli.dataclass_cli``);
the dispatcher only maps the first word to a handler ``(argv) -> exit code``. It is hand-written
rather than tyro's own subcommand union for two reasons: ``blendagger --help`` must stay fast
and torch-free, and building every subcommand's parser up front would import every config
(``worker``'s ``WorkerConfig`` lives beside torch); and ``serve``/``up``/``train``/
``experiment`` read a file or preset first whose values become their flags' defaults, which
needs each subcommand to build its own parser after that. Each package contributes its
subcommands as handler functions in its ``cli`` module (:data:`SUBCOMMANDS` names them), imported
only when their subcommand runs.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence
from typing import Final

import server

Handler = Callable[[Sequence[str]], int]

# name -> (one-line summary, "module:function" handling ``argv`` after the name). Modules are
# imported only when their subcommand runs, so ``blendagger --help`` imports none of them.
SUBCOMMANDS: Final[dict[str, tuple[str, str]]] = {
    "study-sim": (
        "simulated participants take a user study on MuJoCo through the REST API and websocket, then export",
        "server.cli.study_cmd:study_sim_main",
    ),
    "up": (
        "start the policy worker, the server and the station (default: MuJoCo Lift)",
        "server.cli.commands:up_main",
    ),
    "serve": (
        "start the teleoperation server alone (a running worker, or the scripted expert)",
        "server.cli.commands:serve_main",
    ),
    "worker": (
        "serve a policy checkpoint over websocket + msgpack (openpi-compatible arrays)",
        "policy_worker.cli:worker_main",
    ),
    "train": (
        "train a diffusion policy, or IWR fine-tune one from --base-checkpoint (torchrun for DDP)",
        "policy_worker.cli:train_main",
    ),
    "stations": (
        "check a station file against its robot: connect, print one observation and the fence, move nothing",
        "server.cli.stations:stations_main",
    ),
    "demos": (
        "record scripted-expert demonstrations (lift, pick_place_can, door, cupboard_stowing)",
        "robot_adapters.cli:demos_main",
    ),
    "experiment": (
        "run (or resume) the simulated BlenDAgger vs HG-DAgger study",
        "server.cli.experiment:experiment_main",
    ),
    "analyze": (
        "the paper's analysis metrics and Bayes factors on recorded episodes, as a report",
        "server.cli.experiment:analyze_main",
    ),
    "analyze-study": (
        "a user study export's analysis: participant-level Bayes factors, TLX, Likert (Cronbach's alpha)",
        "server.cli.study_analysis_cmd:analyze_study_main",
    ),
    "operator-fit": (
        "estimate an operator's delay, lag, deflection and noise from recorded human input",
        "server.cli.operator_fit_cmd:operator_fit_main",
    ),
    "replay": (
        "re-run the arbitration over recorded episodes under another mode or parameters (open-loop)",
        "server.cli.replay_cmd:replay_main",
    ),
    "export-robomimic": (
        "export recorded episodes as a robomimic HDF5 dataset (env metadata, states, train/valid masks)",
        "server.cli.robomimic_cmd:export_robomimic_main",
    ),
    "import-robomimic": (
        "import a robomimic HDF5 dataset as base demonstrations (.episode files) for `train`",
        "server.cli.robomimic_cmd:import_robomimic_main",
    ),
    "export-lerobot": (
        "export recorded episodes as a LeRobot dataset (LeRobot's writer; BlenDAgger fields as features)",
        "server.cli.lerobot_cmd:export_lerobot_main",
    ),
    "import-lerobot": (
        "import a LeRobot dataset as base demonstrations (.episode files) for `train`",
        "server.cli.lerobot_cmd:import_lerobot_main",
    ),
    "version": ("print the version", ""),
}


def version_main(_argv: Sequence[str]) -> int:
    print(f"blendagger {server.__version__}")
    return 0


def handler(name: str) -> Handler:
    """The function that runs subcommand ``name`` (imports its module)."""
    if name == "version":
        return version_main
    module, _, function = SUBCOMMANDS[name][1].partition(":")
    found: Handler = getattr(importlib.import_module(module), function)
    return found


def usage() -> str:
    width = max(len(name) for name in SUBCOMMANDS)
    lines = [
        "usage: blendagger COMMAND [FLAGS]   (blendagger COMMAND --help lists a command's flags)",
        "",
        "BlenDAgger: blended shared-control teleoperation and DAgger fine-tuning.",
        "",
        "commands:",
    ]
    lines += [f"  {name.ljust(width)}  {summary}" for name, (summary, _) in SUBCOMMANDS.items()]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``blendagger ARGV``; returns the exit code (2 for a usage error)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(usage())
        return 0
    name, rest = args[0], args[1:]
    if name not in SUBCOMMANDS:
        print(f"blendagger: unknown command {name!r}; valid: {', '.join(SUBCOMMANDS)}", file=sys.stderr)
        return 2
    try:
        return int(handler(name)(rest) or 0)
    except SystemExit as exc:  # tyro's --help (0) and usage errors (2)
        if exc.code is None or isinstance(exc.code, int):
            return int(exc.code or 0)
        print(exc.code, file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
