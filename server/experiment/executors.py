"""Executors: who runs the experiment's step graph (``server.experiment.steps``).

* ``LocalExecutor`` (the default): the steps one after another in this process, evaluation
  rollouts in a process pool of ``eval_workers`` (``server.experiment.evaluate``).
* ``RayExecutor`` (``server.experiment.ray_executor``; the optional ``ray`` extra): every step
  a Ray task, independent lineages and training seeds in parallel.

Either way only the driver writes the ledger, atomically, after a step has finished, so a
crash or Ctrl-C leaves a folder that the next run resumes: a step not in the ledger runs
again, reusing the episodes it had already closed.

The protocol and the local executor are defined in ``server.experiment.runner`` (beside the
runner they drive, so the two modules form no import cycle) and re-exported here.
"""

from __future__ import annotations

from server.experiment.runner import Executor, ExecutorName, LocalExecutor

__all__ = ["Executor", "ExecutorName", "LocalExecutor"]
