"""robomimic 0.3.0 (the newest on PyPI) with robosuite 1.5: the one incompatibility and its workaround.

``robomimic.envs.env_robosuite`` 0.3.0 starts with ``import mujoco_py``: robosuite up to 1.3 ran
on mujoco-py, robosuite 1.4+ runs on DeepMind's ``mujoco`` bindings, and mujoco-py (MuJoCo 2.1
binaries, a compiled extension) is not installed with robosuite 1.5. The wrapper uses mujoco-py
for one thing only, the exception type of ``EnvRobosuite.rollout_exceptions``. robomimic's own
later code (0.5.0 on GitHub, not on PyPI) guards the same import and uses no mujoco-py exception
then; :func:`env_utils` does the same from outside: when ``mujoco_py`` cannot be imported it
registers a stand-in module whose ``builder.MujocoException`` is an exception nothing raises,
then imports robomimic's modules unchanged. Everything else of EnvRobosuite (``robosuite.make``
with the file's ``env_kwargs``, ``reset_to`` with ``states`` and ``model``, observations) works
with robosuite 1.5.2 as it is.

robomimic's ``FileUtils`` imports its algorithms, which need torchvision (not installed with the
CPU torch); :func:`env_meta_from_file` reads ``env_args`` exactly as
``FileUtils.get_env_metadata_from_dataset`` does.
"""

from __future__ import annotations

import importlib
import json
import sys
import types
from pathlib import Path
from typing import Any

import h5py


class RobomimicMissing(ImportError):
    """robomimic is not installed."""


class _NeverRaised(Exception):
    """mujoco-py's MujocoException in the stand-in: robosuite 1.5 raises nothing of mujoco-py."""


def _install_mujoco_py_stand_in() -> None:
    try:
        importlib.import_module("mujoco_py")
    except ImportError:
        module = types.ModuleType("mujoco_py")
        builder = types.ModuleType("mujoco_py.builder")
        builder.MujocoException = _NeverRaised  # type: ignore[attr-defined]
        module.builder = builder  # type: ignore[attr-defined]
        module.__doc__ = "stand-in registered by server.interop.robomimic_compat (see its docstring)"
        sys.modules["mujoco_py"] = module
        sys.modules["mujoco_py.builder"] = builder


def env_utils() -> Any:
    """robomimic's ``robomimic.utils.env_utils`` with its robosuite wrapper importable."""
    try:
        importlib.import_module("robomimic")
    except ImportError as exc:
        raise RobomimicMissing(
            "robomimic is not installed: pip install --no-deps robomimic==0.3.0 (see docs/interop.md)"
        ) from exc
    _install_mujoco_py_stand_in()
    importlib.import_module("robomimic.envs.env_robosuite")
    return importlib.import_module("robomimic.utils.env_utils")


def env_meta_from_file(path: Path) -> dict[str, Any]:
    """``env_args`` of a robomimic file, as ``FileUtils.get_env_metadata_from_dataset`` reads it."""
    with h5py.File(path, "r") as file:
        meta: dict[str, Any] = json.loads(file["data"].attrs["env_args"])
    return meta
