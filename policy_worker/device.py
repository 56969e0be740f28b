"""Torch devices by name (``cpu``, ``cuda``, ``cuda:N``), checked before a model is moved there.

``torch_device`` checks that the device exists, so ``blendagger worker --device cuda`` on a
machine without CUDA stops with one line saying so instead of torch's assertion from deep
inside ``.to()``. The torch-free name check (``policy_worker.config.check_device_name``) is what
the configs call in ``__post_init__``.
"""

from __future__ import annotations

import torch

from policy_worker.config import check_device_name
from policy_worker.errors import ConfigError


def torch_device(name: str) -> torch.device:
    """The ``torch.device`` named ``name``; ``ConfigError`` when it is malformed or absent here."""
    check_device_name(name)
    device = torch.device(name)
    if device.type == "cpu":
        return device
    if not torch.cuda.is_available():
        build = torch.version.cuda or "none (a CPU-only build)"
        raise ConfigError(
            f"device {name!r} asked for, but CUDA is not available on this machine (torch "
            f"{torch.__version__}, CUDA {build}); run with --device cpu, or install a CUDA build of "
            "torch on a machine with a GPU"
        )
    count = torch.cuda.device_count()
    if device.index is not None and device.index >= count:
        raise ConfigError(
            f"device {name!r} asked for, but this machine has {count} CUDA device(s): "
            f"cuda:0 .. cuda:{count - 1}"
        )
    return device
