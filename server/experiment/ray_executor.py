"""``blendagger experiment --executor ray``: the step graph as Ray tasks.

Every step of ``server.experiment.steps.graph`` becomes a Ray task as soon as the steps it
depends on are in the ledger, with the step's ``num_cpus``/``num_gpus`` (training asks for a
GPU when ``train_device`` is cuda; Ray then sets ``CUDA_VISIBLE_DEVICES``, so use ``cuda``,
not ``cuda:N``). Lineages (methods) and training seeds share no edges and so run side by side.
An evaluation step is a coordinator task (no CPU of its own) that runs each rollout share of
``evaluate.split_seeds`` as its own task, then summarises them. Each task runs in a fresh
worker process (``max_calls=1``), as the local process pool's ``spawn`` workers do, so no torch
or MuJoCo state carries from one step to the next. A cancelled task (Ctrl-C, or the
test's ``ray.cancel(force=True)``) is not retried: the run stops, the ledger lacks the step, and
the next run resumes it; a worker that dies otherwise is retried by Ray (its default
``max_retries``), which a step allows, since it reuses what it had written.

The tasks return their results to this driver, which alone writes the ledger (atomically, after
each step), so a crash, a killed worker or Ctrl-C leaves a folder that the next run (with either
executor) resumes. When a step fails, the steps already running finish and are recorded, nothing
new starts, and the run stops with the failure.

The steps read and write the experiment folder directly: on a multi-node cluster (``--ray-address``)
the folder must be on storage every node mounts at the same path (NFS, a shared volume). Before
the first step, one task per node checks that it can read the folder's ``config.json``, and every
step checks again, so a node without the folder fails with ``SharedStorageError`` instead of
writing somewhere no one reads.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import ray
from ray.exceptions import RayError, RayTaskError
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from server.experiment.config import ExperimentConfig
from server.experiment.evaluate import EvaluationJob, ShareResult, ShareRunner, run_share
from server.experiment.runner import ExperimentError, ExperimentRunner, Ledger
from server.experiment.steps import Resources, Step, ready


class SharedStorageError(ExperimentError):
    """A Ray node that cannot see the experiment folder."""


@dataclass(frozen=True)
class RayOptions:
    """Which cluster runs the steps."""

    address: str | None = None
    """An existing cluster to join (``ray start --head`` prints it; "auto" finds a local one);
    None: start a local cluster in this process."""
    num_cpus: int | None = None
    """CPUs of the local cluster (None: Ray counts this machine's); ignored with ``address``."""
    num_gpus: int | None = None
    """GPUs of the local cluster (None: Ray counts them); ignored with ``address``."""

    def __post_init__(self) -> None:
        for label, value in (("num_cpus", self.num_cpus), ("num_gpus", self.num_gpus)):
            if value is not None and value < 0:
                raise ValueError(f"ray {label} must be >= 0, got {value}")


def connect(options: RayOptions) -> bool:
    """Join or start the cluster unless this process already has one; whether it started one."""
    if ray.is_initialized():
        return False
    if options.address is not None:
        ray.init(address=options.address, log_to_driver=True)
    else:
        ray.init(num_cpus=options.num_cpus, num_gpus=options.num_gpus, include_dashboard=False)
    return True


def check_folder(root: str) -> str:
    """This node's address if it sees the experiment folder; else ``SharedStorageError``."""
    host = socket.gethostname()
    if not (Path(root) / "config.json").is_file():
        raise SharedStorageError(
            f"Ray node {host} cannot see the experiment folder {root} (no config.json there): on a "
            "multi-node cluster the folder must be on storage every node mounts at the same path"
        )
    return host


_check_folder_task = ray.remote(num_cpus=0)(check_folder)
_share_task = ray.remote(max_calls=1)(run_share)


def _ray_shares(resources: Resources) -> ShareRunner:
    """Runs each rollout share as its own task (called inside an evaluation step's task)."""

    def run(jobs: list[EvaluationJob]) -> list[ShareResult]:
        task = _share_task.options(num_cpus=resources.cpus, num_gpus=resources.gpus)
        return list(ray.get([task.remote(job) for job in jobs]))

    return run


@ray.remote(max_calls=1)
def _step_task(config: ExperimentConfig, root: str, step: Step) -> tuple[Any, float]:
    check_folder(root)
    shares = _ray_shares(step.resources) if step.rollout_shares else None
    runner = ExperimentRunner(config, Path(root), progress=print, run_shares=shares)
    started = time.monotonic()
    result = step.run(runner)
    return result, round(time.monotonic() - started, 1)


def _check_nodes(root: str) -> None:
    """``check_folder`` on every alive node with CPUs."""
    refs = []
    for node in ray.nodes():  # type: ignore[no-untyped-call]
        if node.get("Alive") and node.get("Resources", {}).get("CPU", 0) > 0:
            strategy = NodeAffinitySchedulingStrategy(node_id=node["NodeID"], soft=False)
            refs.append(_check_folder_task.options(scheduling_strategy=strategy).remote(root))
    try:
        ray.get(refs)
    except RayTaskError as exc:
        raise _as_experiment_error(exc, "the shared-storage check") from exc


def _as_experiment_error(exc: RayError, what: str) -> ExperimentError:
    cause = exc.cause if isinstance(exc, RayTaskError) else None
    if isinstance(cause, SharedStorageError):
        return SharedStorageError(str(cause))
    detail = f"{type(cause).__name__}: {cause}" if cause is not None else f"{type(exc).__name__}: {exc}"
    return ExperimentError(f"{what} failed on the Ray cluster ({detail}); run again to resume")


OnSubmit = Callable[[Step, Any], None]


@dataclass(frozen=True)
class RayExecutor:
    """Runs the graph on a Ray cluster; the driver (this process) writes the ledger."""

    options: RayOptions = RayOptions()
    on_submit: OnSubmit | None = None
    """Called with each step and its task's ObjectRef once submitted (tests kill a step with it)."""

    def run(self, runner: ExperimentRunner, steps: list[Step], ledger: Ledger) -> None:
        started_cluster = connect(self.options)
        try:
            self._run(runner, steps, ledger)
        finally:
            if started_cluster:
                ray.shutdown()

    def _submit(self, config: ExperimentConfig, root: str, step: Step) -> Any:
        if step.rollout_shares:  # a coordinator: its shares ask for the step's resources
            return _step_task.options(num_cpus=0, num_gpus=0).remote(config, root, step)
        options = _step_task.options(num_cpus=step.resources.cpus, num_gpus=step.resources.gpus)
        return options.remote(config, root, step)

    def _run(self, runner: ExperimentRunner, steps: list[Step], ledger: Ledger) -> None:
        root = str(runner.paths.root.resolve())
        _check_nodes(root)
        done = {s.key for s in steps if ledger.done(s.key)}
        running: dict[Any, Step] = {}
        failure: ExperimentError | None = None
        try:
            while True:
                if failure is None:
                    for step in ready(steps, done, {s.key for s in running.values()}):
                        ref = self._submit(runner.config, root, step)
                        running[ref] = step
                        runner.say(f"{step.key} ... (ray task)")
                        if self.on_submit is not None:
                            self.on_submit(step, ref)
                if not running:
                    break
                finished, _ = ray.wait(list(running), num_returns=1)
                for ref in finished:
                    step = running.pop(ref)
                    try:
                        result, seconds = ray.get(ref)
                    except RayError as exc:
                        failure = failure or _as_experiment_error(exc, f"step {step.key}")
                        runner.say(f"{step.key} failed: {failure}")
                        continue
                    ledger.record(step.key, {"result": result, "seconds": seconds})
                    done.add(step.key)
                    runner.say(f"{step.key} done in {seconds:.0f} s")
        finally:
            for ref in running:  # Ctrl-C: stop the cluster's work; the ledger is consistent
                ray.cancel(ref, force=True)
        if failure is not None:
            raise failure
        missing = [s.key for s in steps if s.key not in done]
        if missing:
            raise ExperimentError(f"steps never became ready (a dependency is missing): {missing}")
