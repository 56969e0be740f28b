"""``blendagger experiment`` (the simulated study) and ``blendagger analyze`` (the paper's
analysis metrics, Bayes factors and report from episodes).

Handlers import their heavy dependencies lazily; ``analyze`` never imports torch.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from server.experiment.config import ExperimentConfig


def register(sub: Any) -> None:
    """Add ``experiment`` and ``analyze`` to the ``blendagger`` CLI's subparsers."""
    _register_experiment(sub)
    parser = sub.add_parser(
        "analyze",
        help="compute the paper's analysis metrics and Bayes factors and write a report",
        description=(
            "Reads collection and evaluation episodes (and base demonstrations) and writes "
            "report.md, figures and results.json into --out."
        ),
    )
    parser.add_argument(
        "--episodes", type=Path, required=True, help="folder of episodes (searched recursively)"
    )
    parser.add_argument(
        "--training",
        type=Path,
        action="append",
        default=[],
        help="folder of base demonstrations (repeatable)",
    )
    parser.add_argument("--out", type=Path, required=True, help="report folder (created)")
    parser.add_argument(
        "--joint-key", default="robot0_joint_pos", help="observation key with the joint angles"
    )
    parser.add_argument(
        "--block", choices=("task", "participant"), default="task", help="random effect of the RM-ANOVA BF"
    )
    parser.add_argument("--neighbours", type=int, default=10, help="k of the kNN state distance")
    parser.add_argument(
        "--results",
        type=Path,
        action="append",
        default=[],
        help="results.json with more per-episode records to merge, e.g. evaluations (repeatable)",
    )
    parser.add_argument(
        "--reference", default=None, help="method the others are compared with (default blendagger)"
    )
    parser.set_defaults(handler=_analyze)


def _analyze(args: argparse.Namespace) -> int:
    from server.analysis.episode_metrics import MetricsConfig
    from server.analysis.exceptions import AnalysisError
    from server.analysis.pipeline import analyze_folders
    from server.analysis.state_distance import StateDistanceConfig

    command = (
        " ".join(["blendagger", *sys.argv[1:]]) if sys.argv[1:2] == ["analyze"] else "blendagger analyze"
    )
    try:
        config = MetricsConfig(
            joint_key=args.joint_key, state=StateDistanceConfig(neighbours=args.neighbours)
        )
        written = analyze_folders(
            args.episodes,
            args.out,
            args.training,
            config=config,
            extra_results=args.results,
            block=args.block,
            reference=args.reference,
            notes={"command": command, "episodes": str(args.episodes)},
        )
    except AnalysisError as exc:
        print(f"analyze: {exc}", file=sys.stderr)
        return 2
    for warning in written.analysis.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    n = len(written.analysis.results.episodes)
    print(f"{n} episodes analysed; report: {written.report}")
    return 0


def _register_experiment(sub: Any) -> None:
    parser = sub.add_parser(
        "experiment",
        help="run (or resume) the simulated BlenDAgger vs HG-DAgger study",
        description=(
            "scripted demos -> base policy -> per method R rounds of collection with the simulated "
            "operator, IWR fine-tuning from the base checkpoint and autonomous evaluation -> report. "
            "Re-running with the same --out resumes where it stopped."
        ),
    )
    parser.add_argument("--profile", choices=("smoke", "cpu", "paper"), default="smoke")
    parser.add_argument("--config", type=Path, help="TOML/JSON config (overrides --profile)")
    parser.add_argument("--task", default="lift", help="task name (lift, pick_place_can, door, ...)")
    parser.add_argument(
        "--methods",
        default="",
        help=(
            "comma-separated methods: arbitration modes, or human_action_targets; 'ablations' adds "
            "all (default: blendagger,hg_dagger, or the --config file's list)"
        ),
    )
    parser.add_argument("--out", type=Path, required=True, help="experiment folder (resumable)")
    parser.add_argument("--db", default=None, help="database URL (default: sqlite in --out)")
    parser.set_defaults(handler=_experiment)


def config_from_args(args: argparse.Namespace) -> ExperimentConfig:
    """The experiment config the ``experiment`` subcommand's arguments ask for.

    ``--config`` wins over ``--profile``/``--task``; ``--methods``, when given, replaces the
    file's method list (that is how ablation lineages are added to a finished comparison).
    """
    from server.experiment.config import (
        ABLATION_METHODS,
        PAPER_METHODS,
        load_config,
        methods_from_names,
        profile,
    )

    names: list[str] = []
    for name in (n.strip() for n in args.methods.split(",") if n.strip()):
        names.extend(ABLATION_METHODS if name == "ablations" else [name])
    unique = tuple(dict.fromkeys(names))
    if args.config:
        config = load_config(args.config)
        return replace(config, methods=methods_from_names(unique)) if unique else config
    return profile(args.profile, args.task, unique or PAPER_METHODS)


def _experiment(args: argparse.Namespace) -> int:
    from server.experiment.config import ExperimentConfigError
    from server.experiment.runner import ExperimentError, ExperimentRunner

    try:
        config = config_from_args(args)
    except ExperimentConfigError as exc:
        print(f"experiment: {exc}", file=sys.stderr)
        return 2
    out: Path = args.out
    database_url = args.db or f"sqlite:///{(out / 'experiment.db').resolve()}"
    command = " ".join(["blendagger", *sys.argv[1:]])
    runner = ExperimentRunner(config, out, database_url=database_url, progress=print, command=command)
    try:
        report = runner.run()
    except (ExperimentError, ExperimentConfigError) as exc:
        print(f"experiment: {exc}", file=sys.stderr)
        return 2
    print(f"report: {report}")
    return 0
