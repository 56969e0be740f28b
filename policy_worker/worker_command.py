"""The flags of ``blendagger worker``: ``WorkerConfig``'s fields and the process's niceness.

``WorkerConfig`` is torch-free (``policy_worker.worker_config``), so ``blendagger worker --help``
imports no torch; the model is imported only when the worker runs.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Any

import tyro

from policy_worker.errors import ConfigError
from policy_worker.worker_config import WorkerConfig


@dataclass(frozen=True)
class WorkerCommand:
    """Serve a policy checkpoint over websocket + msgpack (openpi-compatible arrays)."""

    config: Annotated[WorkerConfig, tyro.conf.arg(name="")]
    """the worker"""
    nice: int = 0
    """lower this process's CPU priority by N in [0, 19]: for a CPU worker sharing cores with the
    server (blendagger up passes 5), so that under contention the server's threads get the cores first"""

    def __post_init__(self) -> None:
        if not 0 <= self.nice <= 19:
            raise ValueError(f"nice must be in [0, 19], got {self.nice}")


def parse_worker(argv: Sequence[str]) -> WorkerCommand:
    return tyro.cli(
        WorkerCommand, args=list(argv), prog="blendagger worker", config=(tyro.conf.EnumChoicesFromValues,)
    )


def run_worker(command: WorkerCommand) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if command.nice:
        os.nice(command.nice)
    from policy_worker.worker import PolicyWorker  # torch: only once the worker runs

    try:
        worker = PolicyWorker(command.config, policy=_lerobot_policy(command.config))
    except ConfigError as exc:
        print(f"blendagger worker: {exc}", file=sys.stderr)
        return 2
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(worker.serve_forever())
    return 0


def _lerobot_policy(config: WorkerConfig) -> Any:
    """A ``LeRobotPolicy`` for ``--policy-format lerobot`` (None: the worker loads its own)."""
    if config.policy_format != "lerobot" or config.lerobot_dataset is None:
        return None
    from policy_worker.lerobot_runtime import LeRobotMissing

    try:
        from policy_worker.lerobot_policy import LeRobotPolicy

        return LeRobotPolicy.load(config.checkpoint, config.lerobot_dataset, config.device)
    except LeRobotMissing as exc:
        raise ConfigError(str(exc)) from exc
