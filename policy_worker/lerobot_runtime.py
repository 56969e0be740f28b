"""Importing LeRobot (the ``lerobot`` extra) into this project's environment.

Which distribution, and why (also ``docs/interop.md``, "LeRobot"): ``lerobot==0.4.4`` installed
with ``--no-deps`` beside the runtime packages it really uses (the ``lerobot`` extra of
``pyproject.toml``). Its declared requirements cannot be met here: torch < 2.11 (the project runs
2.13), huggingface-hub < 0.36, av < 16, packaging < 26, diffusers < 0.36. The standalone
``lerobot-dataset`` distribution has the same hub, av and packaging pins, installs its code as
``ledataset`` (a copy of ``lerobot.datasets``, so no file clash with ``lerobot``, but two copies of
one writer) and has no policies; 0.5.0 needs Python >= 3.12. ``lerobot`` 0.4.4 gives both the
dataset writer/reader and ``lerobot.policies.diffusion``, and runs on torch 2.13 (tested in
``tests/interop``).

One workaround, here: the only torchvision for torch 2.13 on PyPI (0.28.0) is a CUDA build whose
C++ ops cannot load beside the CPU torch, and its ``_meta_registrations`` then registers fake
kernels for ``torchvision::nms`` / ``qnms`` without checking that the ops exist, so
``import torchvision`` raises. :func:`import_lerobot` declares those two schemas first (when, and
only when, torchvision's extension library does not load), so torchvision's pure-Python parts
(transforms, the ResNet backbones LeRobot uses) import; calling ``nms`` would still fail loudly,
and LeRobot's datasets and diffusion policy never call it.
"""

from __future__ import annotations

import importlib
import importlib.util
import re
import threading
from pathlib import Path
from types import ModuleType
from typing import Any, Final

INSTALL_HINT: Final = (
    "LeRobot interop needs the lerobot extra: pip install -e '.[lerobot]' && "
    "pip install --no-deps lerobot==0.4.4 (docs/interop.md, LeRobot)"
)
_UNGUARDED_OPS: Final = ("nms", "qnms")  # torchvision 0.28 _meta_registrations registers these unguarded
_lock = threading.Lock()
_STATE_NAME: Final = re.compile(r"(?P<key>.+)\[(?P<index>\d+)\]")


class LeRobotMissing(ImportError):
    """LeRobot (or a package it needs) is not installed."""


def _torchvision_extension() -> Path | None:
    """The path of torchvision's C++ extension library, without importing torchvision."""
    spec = importlib.util.find_spec("torchvision")
    if spec is None or not spec.submodule_search_locations:
        return None
    for folder in spec.submodule_search_locations:
        found = sorted(Path(folder).glob("_C*.so"))
        if found:
            return found[0]
    return None


def _prepare_torchvision() -> None:
    import sys

    import torch

    if "torchvision" in sys.modules:
        return
    library = _torchvision_extension()
    if library is None:
        raise LeRobotMissing(f"torchvision is not installed. {INSTALL_HINT}")
    try:
        load: Any = torch.ops.load_library  # untyped in torch
        load(str(library))  # what torchvision's import does first
        return
    except OSError:
        pass  # a CUDA build beside a CPU torch: declare the unguarded schemas (module docstring)
    for op in _UNGUARDED_OPS:
        if not hasattr(torch.ops.torchvision, op):  # not declared yet (a second import_lerobot)
            torch.library.define(
                f"torchvision::{op}", "(Tensor dets, Tensor scores, float iou_threshold) -> Tensor"
            )


def import_lerobot() -> ModuleType:
    """``lerobot``, importable with torchvision (see the module docstring); ``LeRobotMissing``."""
    with _lock:
        if importlib.util.find_spec("lerobot") is None:
            raise LeRobotMissing(f"lerobot is not installed. {INSTALL_HINT}")
        _prepare_torchvision()
        try:
            module = importlib.import_module("lerobot")
            importlib.import_module("lerobot.datasets.lerobot_dataset")  # fails if a dependency is missing
        except ImportError as exc:
            raise LeRobotMissing(f"LeRobot cannot be imported ({exc}). {INSTALL_HINT}") from exc
    return module


def state_names(keys: tuple[str, ...], sizes: tuple[int, ...]) -> list[str]:
    """Dimension names of a LeRobot vector feature made of observation keys: ``key[i]`` each, in
    order (``server.interop.lerobot_export`` writes them, the import and the worker read them)."""
    return [f"{key}[{i}]" for key, size in zip(keys, sizes, strict=True) for i in range(size)]


def split_state_names(names: object) -> list[tuple[str, int]] | None:
    """``[(key, size), ...]`` from names made by :func:`state_names`; None for other names."""
    if not isinstance(names, list) or not names:
        return None
    parts: list[tuple[str, int]] = []
    for name in names:
        match = _STATE_NAME.fullmatch(str(name))
        if match is None:
            return None
        key, index = match["key"], int(match["index"])
        if parts and parts[-1][0] == key and parts[-1][1] == index:
            parts[-1] = (key, index + 1)
        elif index == 0 and all(key != k for k, _ in parts):
            parts.append((key, 1))
        else:
            return None
    return parts
