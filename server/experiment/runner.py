"""The experiment runner: the paper's comparison, unattended, resumable.

Folder layout (``out/``)::

    config.json                      the ExperimentConfig (a resume must match it)
    ledger.json                      completed steps and their results (atomic writes)
    demos/                           scripted base demonstrations (EpisodeSource.DEMO)
    base/checkpoint/                 the base policy
    base/evaluation/                 its evaluation rollouts (round 0, shared by every method)
    methods/<m>/round_<r>/episodes/  collection episodes of method m, round r (its own lineage)
    methods/<m>/round_<r>/seed_<s>/checkpoint/   fine-tuned from base/checkpoint with seed s
    methods/<m>/round_<r>/seed_<s>/evaluation/   its evaluation rollouts
    report/                          report.md, figures, results.json

A step whose key is in the ledger is skipped on resume; inside a step, finished episodes are
kept and only missing ones run again. Fine-tuning round r of method m reads the demos and that
method's rounds 1..r and nothing else; the checkpoint fine-tuned with the first training seed
collects the next round (as in the paper).
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol

from policy_worker.progress import ProgressCallback, TrainingProgress
from server.core.episode_metadata import CHECKPOINT, TRAINING_SEED, provenance
from server.experiment.config import ExperimentConfig, ExperimentConfigError, MethodSpec, SeedPlan
from server.experiment.paths import Paths
from server.experiment.records import record_experiment

if TYPE_CHECKING:
    from server.experiment.evaluate import ShareRunner
    from server.experiment.steps import Step

log = logging.getLogger(__name__)

Progress = Callable[[str], None]


class ExperimentError(RuntimeError):
    """An experiment that cannot go on; the message says what to do."""


@dataclass
class Ledger:
    """Completed steps, persisted atomically after every step."""

    path: Path
    steps: dict[str, Any] = field(default_factory=dict)

    @staticmethod
    def open(path: Path) -> Ledger:
        if path.exists():
            return Ledger(path, json.loads(path.read_text())["steps"])
        return Ledger(path)

    def done(self, key: str) -> bool:
        return key in self.steps

    def record(self, key: str, value: Any) -> None:
        self.steps[key] = value
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"steps": self.steps}, indent=1, default=str))
        os.replace(tmp, self.path)


class ExperimentRunner:
    """Runs (or resumes) one experiment in ``out``."""

    def __init__(
        self,
        config: ExperimentConfig,
        out: Path,
        *,
        database_url: str | None = None,
        progress: Progress | None = None,
        command: str = "",
        run_shares: ShareRunner | None = None,
    ) -> None:
        self.config = config
        self.run_shares = run_shares  # None: evaluation rollouts in a local process pool
        self.paths = Paths(out)
        self.seeds = SeedPlan(base=config.seed)
        self.database_url = database_url
        self.command = command
        self._progress = progress or (lambda message: log.info("%s", message))
        self.max_ticks = config.max_episode_ticks or _task_horizon(config.task)
        self._t0 = time.monotonic()

    def say(self, message: str) -> None:
        self._progress(f"[{time.monotonic() - self._t0:7.0f} s] {message}")

    # ------------------------------------------------------------------ pipeline

    def run(self, executor: Executor | None = None) -> Path:
        """Every step not yet done (by ``executor``: default the local one); the report path."""
        from server.experiment.steps import graph

        root = self.paths.root
        root.mkdir(parents=True, exist_ok=True)
        self._check_config(root / "config.json")
        ledger = Ledger.open(root / "ledger.json")
        (executor or LocalExecutor()).run(self, graph(self.config), ledger)
        report = self._analyze(ledger)
        self._record_database(ledger)
        self.say(f"done: {report}")
        return report

    def _check_config(self, path: Path) -> None:
        """A resume must match the stored config, except that it may add methods (new lineages).

        Adding a lineage to a finished experiment is how ablations are run against the same
        demos, base policy and evaluation seeds as the main comparison; every other field
        (and every stored method's spec) must be unchanged, so no recorded step is reinterpreted.
        """
        wanted = self.config.to_json()
        if path.exists():
            existing = json.loads(path.read_text())
            if existing != wanted:
                added = _added_methods(existing, wanted)
                if added is None:
                    raise ExperimentError(
                        f"{path.parent} holds another experiment's config; resume with the same config "
                        "(adding methods is allowed) or choose a new --out folder"
                    )
                self.say(f"adding lineages to {path.parent}: {', '.join(added)}")
                path.write_text(json.dumps(wanted, indent=2))
        else:
            path.write_text(json.dumps(wanted, indent=2))

    def _step(self, ledger: Ledger, key: str, action: Callable[[], Any]) -> None:
        if ledger.done(key):
            return
        self.say(f"{key} ...")
        started = time.monotonic()
        result = action()
        ledger.record(key, {"result": result, "seconds": round(time.monotonic() - started, 1)})
        self.say(f"{key} done in {time.monotonic() - started:.0f} s")

    # ------------------------------------------------------------------ steps

    def _record_demos(self) -> dict[str, Any]:
        from robot_adapters.demos import record_demos
        from server.experiment.sim_station import SimCameras, mujoco_config

        cfg = self.config
        existing = sorted(self.paths.demos.glob("*.episode")) if self.paths.demos.exists() else []
        if len(existing) < cfg.n_demos:
            seed = self.seeds.demo_seeds(1)[0]
            cameras = SimCameras(cfg.cameras, cfg.camera_size_px, cfg.camera_size_px)  # () for low-dim
            record_demos(
                cfg.task,
                cfg.n_demos,
                self.paths.demos,
                seed=seed,
                config=mujoco_config(cfg.task, cameras, seed),
            )
        paths = sorted(self.paths.demos.glob("*.episode"))
        if len(paths) < cfg.n_demos:
            raise ExperimentError(f"recorded {len(paths)} demos, wanted {cfg.n_demos}")
        return {"n_demos": len(paths)}

    def _train_kwargs(self) -> dict[str, Any]:
        batch = {"batch_size": self.config.batch_size} if self.config.batch_size else {}
        return {**batch, "device": self.config.train_device}

    def _train_base(self) -> dict[str, Any]:
        from policy_worker.training import base_config, train_policy

        cfg = self.config
        config = base_config(
            cfg.policy_preset,
            (self.paths.demos,),
            self.paths.base_checkpoint,
            num_steps=cfg.base_train_steps,
            seed=cfg.training_seeds[0],
            resume=True,
            torch_threads=1,  # 2 threads on a shared 2-core CPU run ~10x slower
            **self._train_kwargs(),
        )
        checkpoint = train_policy(config, self._training_progress("base/train"))
        return {"checkpoint": str(checkpoint), "checkpoint_id": _checkpoint_id(checkpoint)}

    def _training_progress(self, label: str) -> ProgressCallback:
        """Says one line per tenth of a training run (step, loss, samples/s)."""
        said = [0]

        def on_progress(progress: TrainingProgress) -> None:
            tenth = progress.step * 10 // progress.total_steps
            if tenth > said[0]:
                said[0] = tenth
                self.say(f"{label}: {progress.describe()}")

        return on_progress

    def _evaluate_into(
        self, checkpoint: Path, out: Path, prefix: str, metadata: dict[str, Any]
    ) -> dict[str, Any]:
        from server.experiment.evaluate import evaluate_checkpoint

        cfg = self.config
        summary = evaluate_checkpoint(
            checkpoint,
            cfg.task,
            self.seeds.evaluation_seeds(cfg.eval_rollouts),
            self.max_ticks,
            cfg.eval_workers,
            out,
            prefix,
            metadata,
            self.run_shares,
        )
        self.say(f"{prefix}: success {summary.success_rate:.2f}, subtasks {summary.subtask_rates}")
        return summary.to_json()

    def _evaluate_base(self) -> dict[str, Any]:
        metadata = provenance(
            round_index=0, method="base", more={TRAINING_SEED: self.config.training_seeds[0]}
        )
        return self._evaluate_into(
            self.paths.base_checkpoint, self.paths.base_evaluation, "eval-base", metadata
        )

    def _collect_checkpoint(self, method: MethodSpec, round_index: int) -> Path:
        if round_index == 1:
            return self.paths.base_checkpoint
        return self.paths.checkpoint(method, round_index - 1, self.config.training_seeds[0])

    def _collect(self, method: MethodSpec, round_index: int) -> dict[str, Any]:
        from server.experiment.collect import collect_episodes

        cfg = self.config
        seeds = self.seeds.collection_seeds(round_index, cfg.episodes_per_round)
        checkpoint = self._collect_checkpoint(method, round_index)
        metadata = provenance(
            round_index=round_index,
            lineage=method.name,
            method=method.name,
            more={CHECKPOINT: str(checkpoint)},
        )
        summaries = collect_episodes(
            task=cfg.task,
            checkpoint=checkpoint,
            method=method,
            seeds=seeds,
            out_dir=self.paths.episodes(method, round_index),
            max_ticks=self.max_ticks,
            operator_preset=cfg.operator_preset,
            operator_model=cfg.operator_model,
            metadata=metadata,
            id_prefix=f"{method.name}-r{round_index}",
        )
        return {"checkpoint": str(checkpoint), "seeds": seeds, "episodes": summaries}

    def _fine_tune(self, method: MethodSpec, round_index: int, seed: int) -> dict[str, Any]:
        from policy_worker.training import fine_tune

        cfg = self.config
        data = self.paths.lineage_data(method, round_index)
        checkpoint = fine_tune(
            self.paths.base_checkpoint,
            data,
            self.paths.checkpoint(method, round_index, seed),
            num_steps=cfg.finetune_steps,
            dr_setting=cfg.dr_setting,
            seed=seed,
            resume=True,
            torch_threads=1,  # 2 threads on a shared 2-core CPU run ~10x slower
            on_progress=self._training_progress(f"{method.name}/round_{round_index}/seed_{seed}"),
            **self._train_kwargs(),
        )
        return {
            "checkpoint": str(checkpoint),
            "checkpoint_id": _checkpoint_id(checkpoint),
            "base_checkpoint_id": _checkpoint_info(checkpoint).get("base_checkpoint_id"),
            "data_dirs": [str(d) for d in data],
        }

    def _evaluate(self, method: MethodSpec, round_index: int, seed: int) -> dict[str, Any]:
        metadata = provenance(
            round_index=round_index, lineage=method.name, method=method.name, more={TRAINING_SEED: seed}
        )
        return self._evaluate_into(
            self.paths.checkpoint(method, round_index, seed),
            self.paths.evaluation(method, round_index, seed),
            f"eval-{method.name}-r{round_index}-t{seed}",
            metadata,
        )

    # ------------------------------------------------------------------ outputs

    def _analyze(self, ledger: Ledger) -> Path:
        from server.analysis.pipeline import analyze_folders

        written = analyze_folders(
            self.paths.root / "methods",
            self.paths.root / "report",
            training=(self.paths.demos, self.paths.base_evaluation),  # demos: training states
            checkpoints=(self.paths.base_checkpoint,),  # its loss curve; the others are under methods/
            notes={"command": self.command, "profile": self.config.profile, "task": self.config.task},
        )
        ledger.record("report", {"result": str(written.report), "seconds": 0})
        return Path(written.report)

    def _record_database(self, ledger: Ledger) -> None:
        if self.database_url is None:
            return
        record_experiment(self.database_url, self.config, self.paths.root, ledger.steps)


def _task_horizon(task: str) -> int:
    """The task's own episode length (600 ticks for a robosuite env the project does not know)."""
    from robot_adapters.tasks import task_def

    return int(task_def(task).horizon_steps)


def _checkpoint_info(checkpoint: Path) -> dict[str, Any]:
    from policy_worker.checkpoint import read_checkpoint_config

    info: dict[str, Any] = read_checkpoint_config(checkpoint).get("info", {})
    return info


def _checkpoint_id(checkpoint: Path) -> str:
    from policy_worker.checkpoint import read_checkpoint_config

    return str(read_checkpoint_config(checkpoint).get("checkpoint_id", ""))


__all__ = ["ExperimentConfigError", "ExperimentError", "ExperimentRunner", "Ledger", "Paths"]


def _added_methods(existing: dict[str, Any], wanted: dict[str, Any]) -> list[str] | None:
    """Names of the methods ``wanted`` adds to ``existing``, or None if anything else differs."""
    rest_existing = {k: v for k, v in existing.items() if k != "methods"}
    rest_wanted = {k: v for k, v in wanted.items() if k != "methods"}
    if rest_existing != rest_wanted:
        return None
    wanted_by_name = {m["name"]: m for m in wanted["methods"]}
    if any(wanted_by_name.get(m["name"]) != m for m in existing["methods"]):
        return None
    known = {m["name"] for m in existing["methods"]}
    return [m["name"] for m in wanted["methods"] if m["name"] not in known]


# ----------------------------------------------------------------- executors
# Who runs the step graph (``server.experiment.steps``). They live here, beside the runner they
# drive, so that the runner and its executors form no import cycle; ``server.experiment.executors``
# re-exports them, and ``server.experiment.ray_executor`` adds the Ray one.

ExecutorName = Literal["local", "ray"]


class Executor(Protocol):
    def run(self, runner: ExperimentRunner, steps: list[Step], ledger: Ledger) -> None:
        """Run every step of ``steps`` not in ``ledger`` and record each in it."""
        ...


@dataclass(frozen=True)
class LocalExecutor:
    """The steps in graph order, in this process (the runner's behaviour before executors)."""

    def run(self, runner: ExperimentRunner, steps: list[Step], ledger: Ledger) -> None:
        for step in steps:
            runner._step(ledger, step.key, partial(step.run, runner))
