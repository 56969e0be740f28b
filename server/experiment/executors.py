"""Executors: who runs the experiment's step graph (``server.experiment.steps``).

* ``LocalExecutor`` (the default): the steps one after another in this process, evaluation
  rollouts in a process pool of ``eval_workers`` (``server.experiment.evaluate``).
* ``RayExecutor`` (``server.experiment.ray_executor``; the optional ``ray`` extra): every step
  a Ray task, independent lineages and training seeds in parallel.

Either way only the driver writes the ledger, atomically, after a step has finished, so a
crash or Ctrl-C leaves a folder that the next run resumes: a step not in the ledger runs
again, reusing the episodes it had already closed.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING, Literal, Protocol

if TYPE_CHECKING:
    from server.experiment.runner import ExperimentRunner, Ledger
    from server.experiment.steps import Step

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
