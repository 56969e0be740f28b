"""``blendagger experiment`` (the simulated study) and ``blendagger analyze`` (the paper's
analysis metrics, Bayes factors and report from episodes).

The flags are the configs' fields (``ExperimentConfig``, ``MetricsConfig``) with their
docstrings as help. ``experiment`` reads ``--profile`` or ``--config FILE`` first; its values are
the defaults the other flags override. Handlers import their heavy dependencies lazily;
``analyze`` never imports torch.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

import tyro

from server.analysis.episode_metrics import MetricsConfig
from server.cli.dataclass_cli import flag_value, parse
from server.experiment.config import (
    ABLATION_METHODS,
    ExperimentConfig,
    ExperimentConfigError,
    load_config,
    methods_from_names,
    profile,
)

if TYPE_CHECKING:
    from server.experiment.executors import Executor

_FLAT = tyro.conf.arg(name="")
ProfileName = Literal["smoke", "cpu", "cpu-visual", "paper"]  # server.experiment.config.PROFILE_NAMES


@dataclass(frozen=True)
class AnalyzeCommand:
    """Compute the paper's analysis metrics and Bayes factors and write a report: reads collection
    and evaluation episodes (and base demonstrations), writes report.md, figures and results.json."""

    episodes: Path
    """folder of episodes (searched recursively)"""
    out: Path
    """report folder (created)"""
    training: Annotated[tuple[Path, ...], tyro.conf.UseAppendAction] = ()
    """folder of base demonstrations (repeatable)"""
    results: Annotated[tuple[Path, ...], tyro.conf.UseAppendAction] = ()
    """results.json with more per-episode records to merge, e.g. evaluations (repeatable)"""
    block: Literal["task", "participant"] = "task"
    """random effect of the RM-ANOVA Bayes factor"""
    reference: str | None = None
    """method the others are compared with (None: blendagger)"""
    metrics: Annotated[MetricsConfig, _FLAT] = field(default_factory=MetricsConfig)
    """the metrics' settings"""


@dataclass(frozen=True)
class ExperimentCommand:
    """Run (or resume) the simulated BlenDAgger vs HG-DAgger study: scripted demos -> base policy ->
    per method R rounds of collection with the simulated operator, IWR fine-tuning from the base
    checkpoint and autonomous evaluation -> report. Re-running with the same --out resumes."""

    out: Path
    """experiment folder (resumable)"""
    profile: ProfileName = "smoke"
    """sizes: smoke (minutes, CI), cpu (about two hours per task on 2 cores, low-dim), cpu-visual (cpu's
    sizes on two rendered 84x84 cameras), paper (the paper's, paper-sim on 3 cameras at 128x128)"""
    config_file: Annotated[Path | None, tyro.conf.arg(name="config")] = None
    """TOML/JSON experiment config (replaces --profile); the flags below override it"""
    methods: str = ""
    """comma-separated methods: arbitration modes, or human_action_targets; 'ablations' adds all
    (default: blendagger,hg_dagger, or the config file's list); given, it replaces the file's list"""
    db: str | None = None
    """database URL (None: sqlite in --out)"""
    executor: Literal["local", "ray"] = "local"
    """local (steps in turn, evaluation in a process pool) or ray (steps as Ray tasks: lineages and
    seeds in parallel; needs the `ray` extra; a multi-node cluster needs --out on shared storage)"""
    ray_address: str | None = None
    """Ray cluster to join (e.g. auto, or ray://host:10001); None: start a local one"""
    ray_num_cpus: int | None = None
    """CPUs of the local Ray cluster (None: all of this machine's)"""
    experiment: Annotated[ExperimentConfig, _FLAT] = field(default_factory=lambda: profile("smoke"))
    """the experiment (its methods and profile are the flags above)"""


def parse_experiment(argv: Sequence[str]) -> ExperimentCommand:
    """The command ``argv`` asks for, its ``experiment`` the config to run.

    Precedence: profile (``--profile``) or file (``--config``) < flags; ``--methods``, when given,
    replaces the file's method list (that is how ablation lineages are added to a finished run).
    """
    config_file = flag_value(argv, "--config")
    name = flag_value(argv, "--profile") or "smoke"
    base = load_config(Path(config_file)) if config_file else profile(name)
    default = ExperimentCommand(out=tyro.MISSING, experiment=base)
    command = parse(ExperimentCommand, argv, "blendagger experiment", default=default)
    names: list[str] = []
    for method in (n.strip() for n in command.methods.split(",") if n.strip()):
        names.extend(ABLATION_METHODS if method == "ablations" else [method])
    unique = tuple(dict.fromkeys(names))
    if not unique:
        return command
    return replace(command, experiment=replace(command.experiment, methods=methods_from_names(unique)))


def analyze_main(argv: Sequence[str]) -> int:
    return _analyze(parse(AnalyzeCommand, argv, "blendagger analyze"))


def experiment_main(argv: Sequence[str]) -> int:
    try:
        command = parse_experiment(argv)
    except ExperimentConfigError as exc:
        print(f"blendagger experiment: {exc}", file=sys.stderr)
        return 2
    return _experiment(command)


def _analyze(command: AnalyzeCommand) -> int:
    from server.analysis.exceptions import AnalysisError
    from server.analysis.pipeline import analyze_folders

    args = sys.argv[1:]
    invoked = " ".join(["blendagger", *args]) if args[:1] == ["analyze"] else "blendagger analyze"
    try:
        written = analyze_folders(
            command.episodes,
            command.out,
            command.training,
            config=command.metrics,
            extra_results=command.results,
            block=command.block,
            reference=command.reference,
            notes={"command": invoked, "episodes": str(command.episodes)},
        )
    except AnalysisError as exc:
        print(f"analyze: {exc}", file=sys.stderr)
        return 2
    for warning in written.analysis.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    n = len(written.analysis.results.episodes)
    print(f"{n} episodes analysed; report: {written.report}")
    return 0


def _experiment(command: ExperimentCommand) -> int:
    from server.experiment.runner import ExperimentError, ExperimentRunner

    out = command.out
    database_url = command.db or f"sqlite:///{(out / 'experiment.db').resolve()}"
    invoked = " ".join(["blendagger", *sys.argv[1:]])
    runner = ExperimentRunner(
        command.experiment, out, database_url=database_url, progress=print, command=invoked
    )
    try:
        report = runner.run(_executor(command))
    except (ExperimentError, ExperimentConfigError) as exc:
        print(f"experiment: {exc}", file=sys.stderr)
        return 2
    print(f"report: {report}")
    return 0


def _executor(command: ExperimentCommand) -> Executor | None:
    """The executor --executor names (None: the runner's default, local)."""
    if command.executor == "local":
        return None
    try:
        from server.experiment.ray_executor import RayExecutor, RayOptions
    except ImportError as exc:
        raise ExperimentConfigError(
            f"--executor ray needs Ray ({exc}): pip install 'blendagger[ray]'"
        ) from exc
    return RayExecutor(RayOptions(address=command.ray_address, num_cpus=command.ray_num_cpus))
