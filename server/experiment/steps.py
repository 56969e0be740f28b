"""The experiment as a dependency graph of steps, for the executors to run.

Each step has the key it is recorded under in the ledger, the keys it depends on, the
resources it asks a scheduler for, and its action: a picklable call of one of
``ExperimentRunner``'s step methods (``operator.methodcaller``), so a step can run in another
process or on another node that rebuilds the runner from the config and the folder.

The edges are the data each step reads::

    demos -> base/train -> base/evaluate
                        -> <m>/round_1/collect -> <m>/round_1/seed_<s>/fine_tune -> .../evaluate
    <m>/round_<r-1>/seed_<first>/fine_tune -> <m>/round_<r>/collect   (the next round's policy)

Fine-tuning round r reads the demos, the base checkpoint and the method's rounds 1..r: all
are upstream of its round's collection. Methods (lineages) and training seeds share no edges,
so they may run in parallel. ``graph`` lists the steps in the order the local executor runs
them (the runner's order before the graph existed), which is a topological order.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from operator import methodcaller
from typing import Any, Final

from server.experiment.config import ExperimentConfig, MethodSpec

REPORT_KEY: Final = "report"  # recorded by the runner after every step of the graph


class StepGraphError(ValueError):
    """A graph whose dependencies name a missing step, or form a cycle."""


@dataclass(frozen=True)
class Resources:
    """What one task of a step asks the scheduler for (Ray's num_cpus and num_gpus)."""

    cpus: float = 1.0
    gpus: float = 0.0

    def __post_init__(self) -> None:
        if self.cpus < 0 or self.gpus < 0:
            raise ValueError(f"resources must be >= 0, got cpus={self.cpus}, gpus={self.gpus}")


@dataclass(frozen=True)
class Step:
    """One ledger entry's work."""

    key: str
    deps: tuple[str, ...]
    resources: Resources
    action: Callable[[Any], Any]
    """Called with the ``ExperimentRunner``; returns the step's JSON-able result."""
    rollout_shares: int = 0
    """Evaluation steps: the number of rollout shares (one task each on Ray); 0 otherwise."""

    def run(self, runner: Any) -> Any:
        return self.action(runner)


def _training_resources(config: ExperimentConfig) -> Resources:
    # torch_threads=1 in the runner: one core, plus the GPU when training runs on CUDA
    return Resources(cpus=1.0, gpus=1.0 if config.train_device.startswith("cuda") else 0.0)


def graph(config: ExperimentConfig) -> list[Step]:
    """Every step of ``config``'s experiment, in the local executor's order."""
    cpu = Resources(cpus=1.0)
    train = _training_resources(config)
    shares = min(config.eval_workers, config.eval_rollouts)  # evaluate.split_seeds' count
    steps = [
        Step("demos", (), cpu, methodcaller("_record_demos")),
        Step("base/train", ("demos",), train, methodcaller("_train_base")),
        Step("base/evaluate", ("base/train",), cpu, methodcaller("_evaluate_base"), shares),
    ]
    first_seed = config.training_seeds[0]
    for method in config.methods:
        for r in range(1, config.rounds + 1):
            collect = collect_key(method, r)
            policy = "base/train" if r == 1 else f"{seed_key(method, r - 1, first_seed)}/fine_tune"
            steps.append(Step(collect, (policy,), cpu, methodcaller("_collect", method, r)))
            for seed in config.training_seeds:
                key = seed_key(method, r, seed)
                steps.append(
                    Step(
                        f"{key}/fine_tune",
                        (collect, "base/train"),
                        train,
                        methodcaller("_fine_tune", method, r, seed),
                    )
                )
                steps.append(
                    Step(
                        f"{key}/evaluate",
                        (f"{key}/fine_tune",),
                        cpu,
                        methodcaller("_evaluate", method, r, seed),
                        shares,
                    )
                )
    check_graph(steps)
    return steps


def collect_key(method: MethodSpec, round_index: int) -> str:
    return f"{method.name}/round_{round_index}/collect"


def seed_key(method: MethodSpec, round_index: int, seed: int) -> str:
    return f"{method.name}/round_{round_index}/seed_{seed}"


def check_graph(steps: Iterable[Step]) -> None:
    """Unique keys, every dependency a step listed before its dependant (so no cycle)."""
    seen: set[str] = set()
    for step in steps:
        if step.key in seen:
            raise StepGraphError(f"step {step.key!r} is listed twice")
        missing = [d for d in step.deps if d not in seen]
        if missing:
            raise StepGraphError(f"step {step.key!r} depends on {missing}, which are not listed before it")
        seen.add(step.key)


def ready(steps: Iterable[Step], done: set[str], started: set[str]) -> list[Step]:
    """The steps not done nor started whose dependencies are all done (graph order)."""
    return [s for s in steps if s.key not in done and s.key not in started and set(s.deps) <= done]
