"""A checkpoint is one directory: config, EMA weights, normalisation, kNN index + calibration.

Layout::

    <dir>/config.json          model config, observation layout, ids, training summary
    <dir>/weights.pt           EMA state dict of the DiffusionPolicyModel (torch.save, weights only)
    <dir>/normalization.npz    per-dimension low-dim and action normalisation
    <dir>/knn/                 embeddings.npy, calibration.json, hnsw.bin (approximate index only)
    <dir>/train_state.pt       optimiser / scheduler / step, for resuming (training only)
    <dir>/losses.csv           one row per gradient step (server.core.loss_log; training only)

Each file is written to a temporary name and renamed into place, ``config.json`` last, so a
reader that sees a ``config.json`` sees the files it describes.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from policy_worker.config import ModelConfig, model_config_from_json, model_config_to_json, read_json
from policy_worker.dataset import ObservationLayout
from policy_worker.errors import CheckpointError, CheckpointPathError, ConfigError
from policy_worker.knn import KnnUncertainty
from policy_worker.model import DiffusionPolicyModel
from policy_worker.normalization import Normalization
from server.core.checkpoint_paths import CheckpointPathRefused, confine_to_roots

CHECKPOINT_FORMAT = 1


@dataclass
class LoadedCheckpoint:
    path: Path
    model: DiffusionPolicyModel
    knn: KnnUncertainty
    layout: ObservationLayout
    config: ModelConfig
    normalization: Normalization
    checkpoint_id: str
    policy_name: str
    info: dict[str, Any]


def _atomic_write(path: Path, write: Any) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def save_checkpoint(
    directory: Path,
    model: DiffusionPolicyModel,
    normalization: Normalization,
    knn: KnnUncertainty,
    checkpoint_id: str,
    policy_name: str,
    info: dict[str, Any],
) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    _atomic_write(directory / "weights.pt", lambda p: torch.save(state, p))
    _atomic_write(directory / "normalization.npz", normalization.save)
    knn.save(directory / "knn")
    config = {
        "format": CHECKPOINT_FORMAT,
        "checkpoint_id": checkpoint_id,
        "policy_name": policy_name,
        "model": model_config_to_json(model.config),
        "layout": model.layout.to_json(),
        "info": info,
    }
    _atomic_write(
        directory / "config.json", lambda p: p.write_text(json.dumps(config, indent=2, default=str))
    )
    return directory


def read_checkpoint_config(directory: Path) -> dict[str, Any]:
    path = Path(directory) / "config.json"
    if not path.is_file():
        raise CheckpointError(f"{directory} is not a checkpoint (no config.json)")
    data = read_json(path)
    if data.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"checkpoint format {data.get('format')}; this worker reads {CHECKPOINT_FORMAT}"
        )
    return data


def resolve_checkpoint_path(path: str | Path, roots: Sequence[Path]) -> Path:
    """``path`` resolved (symlinks, ``..``) if it lies under one of ``roots``, else ``CheckpointPathError``.

    A relative path is taken relative to ``roots[0]``, never the process's working directory
    (the rule is ``server.core.checkpoint_paths``, shared with the lab API).
    """
    if not roots:
        raise ConfigError("no checkpoint roots configured: the worker can load nothing")
    try:
        return confine_to_roots(path, roots)
    except CheckpointPathRefused as exc:
        raise CheckpointPathError(f"{exc} (worker checkpoint_roots)") from exc


def load_checkpoint(directory: Path, device: str = "cpu") -> LoadedCheckpoint:
    directory = Path(directory)
    data = read_checkpoint_config(directory)
    config = model_config_from_json(data["model"])
    layout = ObservationLayout.from_json(data["layout"])
    normalization = Normalization.load(directory / "normalization.npz")
    model = DiffusionPolicyModel(layout, config, normalization)
    try:
        state = torch.load(directory / "weights.pt", map_location="cpu", weights_only=True)
        model.load_state_dict(state)
    except (OSError, RuntimeError) as exc:
        raise CheckpointError(f"cannot load weights from {directory}: {exc}") from exc
    model.to(device).eval()
    knn = KnnUncertainty.load(directory / "knn")
    return LoadedCheckpoint(
        directory,
        model,
        knn,
        layout,
        config,
        normalization,
        str(data["checkpoint_id"]),
        str(data["policy_name"]),
        dict(data.get("info", {})),
    )
