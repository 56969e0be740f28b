"""``blendagger train`` and ``blendagger worker``; torch is imported only inside the handlers.

Their flags are ``TrainConfig``'s fields (with ``ModelConfig``'s as ``--model.*`` and
``KnnConfig``'s as ``--knn.*``) and ``WorkerConfig``'s (``policy_worker.worker_command``),
with the fields' docstrings as help. ``train``'s defaults are the dataclass's, then the preset's
(``--preset``; base training) or the fine-tune recipe of the base checkpoint's preset
(``--base-checkpoint``), then the flags.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Final

import tyro

from policy_worker.config import (
    TrainConfig,
    base_training_values,
    fine_tune_values,
    read_json,
)
from policy_worker.errors import ConfigError
from policy_worker.progress import console_progress

MARKERS: Final = (tyro.conf.EnumChoicesFromValues,)


def flag_value(argv: Sequence[str], flag: str) -> str | None:
    """The value of ``flag`` in ``argv`` (``--flag V`` or ``--flag=V``; the last one wins)."""
    value: str | None = None
    for i, arg in enumerate(argv):
        if arg == flag and i + 1 < len(argv):
            value = argv[i + 1]
        elif arg.startswith(flag + "="):
            value = arg.split("=", 1)[1]
    return value


def train_defaults(argv: Sequence[str]) -> TrainConfig:
    """The defaults ``train``'s flags override: the preset's, or the base checkpoint's recipe.

    ``data_dirs`` and ``output_dir`` are ``tyro.MISSING``: required flags.
    """
    base = flag_value(argv, "--base-checkpoint")
    if base is None:
        values = base_training_values(flag_value(argv, "--preset") or "cpu-small")
    else:
        config_json = Path(base) / "config.json"
        info = read_json(config_json).get("info", {}) if config_json.is_file() else {}
        values = fine_tune_values(str(info.get("preset", "cpu-small")), Path(base))
    # TrainConfig refuses empty data_dirs; tyro.MISSING is a placeholder it lets through.
    return TrainConfig(data_dirs=tyro.MISSING, output_dir=tyro.MISSING, **values)


def parse_train(argv: Sequence[str]) -> TrainConfig:
    """The ``TrainConfig`` ``train ARGV`` asks for. An explicit ``--num-steps`` without
    ``--epochs`` clears the fine-tune recipe's epochs (which would override it)."""
    config = tyro.cli(
        TrainConfig, args=list(argv), prog="blendagger train", default=train_defaults(argv), config=MARKERS
    )
    given = {a.split("=", 1)[0] for a in argv}
    if "--num-steps" in given and "--epochs" not in given and config.epochs is not None:
        config = dataclasses.replace(config, epochs=None)
    return config


def train_main(argv: Sequence[str]) -> int:
    try:
        config = parse_train(argv)
    except ConfigError as exc:
        print(f"blendagger train: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from policy_worker.training import train_policy

    try:
        out = train_policy(config, console_progress(config.progress))
    except ConfigError as exc:  # e.g. --device cuda without CUDA, a crop larger than the images
        print(f"blendagger train: {exc}", file=sys.stderr)
        return 2
    print(f"checkpoint: {out}")
    return 0


def worker_main(argv: Sequence[str]) -> int:
    from policy_worker.worker_command import parse_worker, run_worker

    try:
        command = parse_worker(argv)
    except ConfigError as exc:  # a field's own check, e.g. --device cuda0
        print(f"blendagger worker: {exc}", file=sys.stderr)
        return 2
    return run_worker(command)
