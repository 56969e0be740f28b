"""Base training and IWR fine-tuning of the diffusion policy; runs alone or under ``torchrun``.

``train_policy(config) -> Path`` trains and writes a checkpoint directory (``config.output_dir``);
``fine_tune(base, data_dirs, output_dir, ...)`` starts from a base checkpoint with the visual
encoder frozen, AdamW at 1e-4 with a constant-with-warmup schedule, on the aggregated episodes of
every round with IWR sampling. Under ``torchrun`` (``WORLD_SIZE`` > 1) the model is wrapped in
DistributedDataParallel (gloo on CPU, NCCL on CUDA; ``--device cuda`` puts each rank on its
``LOCAL_RANK`` GPU), the global batch is split across ranks and rank 0 writes the checkpoint.

Progress: after every step rank 0 appends a row to ``<output_dir>/losses.csv``
(``server.core.loss_log``; a resumed run keeps the rows up to its resume step and appends, a
fine-tune writes its own file in its own folder) and calls ``on_progress`` with a
``policy_worker.progress.TrainingProgress``. Nothing here draws to the console.

Determinism: model init uses ``seed``; step s on rank r draws its batch, noise, diffusion steps
and crops from generators seeded with (seed, r, s), so a resumed run continues exactly.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from diffusers.optimization import get_scheduler
from torch import distributed as dist
from torch.nn.parallel import DistributedDataParallel

from policy_worker.checkpoint import load_checkpoint, save_checkpoint
from policy_worker.config import TrainConfig, base_training_values, fine_tune_values
from policy_worker.dataset import BatchSampler, EpisodeDataset
from policy_worker.device import torch_device
from policy_worker.errors import DatasetError
from policy_worker.knn import KnnUncertainty
from policy_worker.model import DiffusionPolicyModel, Ema
from policy_worker.normalization import Normalization, RangeNormalizer
from policy_worker.progress import ProgressCallback, TrainingProgress
from server.core.loss_log import LOSS_LOG_NAME, LossLogWriter, LossRow

log = logging.getLogger(__name__)
TRAIN_STATE = "train_state.pt"


def _setup_distributed(device: str) -> tuple[int, int, bool]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, False
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
        return dist.get_rank(), world, True
    return dist.get_rank(), world, False


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence(list(parts)).generate_state(1, dtype=np.uint64)[0]) >> 1


def _to_tensors(batch: dict[str, Any], device: str) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.ascontiguousarray(v)).to(device) for k, v in batch.items()}


def embed_dataset(
    model: DiffusionPolicyModel, dataset: EpisodeDataset, chunk: int = 1024
) -> npt.NDArray[np.float32]:
    """Per-step embeddings of every anchor's newest observation: (N, F) float32."""
    model.eval()
    parts = []
    device = next(model.parameters()).device
    with torch.no_grad():
        for start in range(0, len(dataset), chunk):
            idx = np.arange(start, min(start + chunk, len(dataset)))
            parts.append(
                model.embed(_to_tensors(dataset.anchor_observations(idx), str(device))).cpu().numpy()
            )
    out: npt.NDArray[np.float32] = np.concatenate(parts).astype(np.float32)
    return out


def _build_model(config: TrainConfig, dataset: EpisodeDataset) -> tuple[DiffusionPolicyModel, str | None]:
    if config.base_checkpoint is None:
        normalization = Normalization(
            RangeNormalizer.fit(dataset.low_dim), RangeNormalizer.fit(dataset.actions)
        )
        return DiffusionPolicyModel(dataset.layout, config.model, normalization), None
    base = load_checkpoint(config.base_checkpoint)
    if base.layout.shapes != dataset.layout.shapes:
        raise DatasetError(
            f"episodes have keys {dataset.layout.shapes}, the base checkpoint {base.layout.shapes}"
        )
    return base.model, base.checkpoint_id


@dataclass
class TrainResult:
    checkpoint: Path
    ema_model: DiffusionPolicyModel  # this rank's EMA weights (identical on every DDP rank)
    losses: list[float]
    rank: int
    world_size: int


class _StepLog:
    """Rank 0's output after each step: a ``losses.csv`` row, then the caller's callback."""

    def __init__(
        self,
        writer: LossLogWriter,
        on_progress: ProgressCallback | None,
        start: int,
        total: int,
        samples_per_step: int,
    ) -> None:
        self._writer = writer
        self._on_progress = on_progress
        self._start, self._total, self._samples_per_step = start, total, samples_per_step
        self._t0 = time.perf_counter()

    def __call__(self, step: int, loss: float, lr: float) -> None:
        elapsed_s = time.perf_counter() - self._t0
        rate = (step - self._start) * self._samples_per_step / max(elapsed_s, 1e-9)
        self._writer.append(LossRow(step, loss, lr, rate, elapsed_s))
        if self._on_progress is not None:
            self._on_progress(TrainingProgress(step, self._total, loss, lr, rate, elapsed_s))


def train_policy(config: TrainConfig, on_progress: ProgressCallback | None = None) -> Path:
    """Train (or fine-tune, when ``config.base_checkpoint`` is set); return the checkpoint dir.

    ``on_progress`` is called after every gradient step (on rank 0 only under DDP).
    """
    return run_training(config, on_progress).checkpoint


def run_training(config: TrainConfig, on_progress: ProgressCallback | None = None) -> TrainResult:  # noqa: PLR0912
    """``train_policy`` returning this rank's EMA model and losses too."""
    torch_device(config.device)  # a missing CUDA device stops here, before any data is read
    rank, world, owns_group = _setup_distributed(config.device)
    if world > 1 and config.device == "cuda":  # torchrun: one GPU per rank, not all on cuda:0
        local_rank = int(os.environ.get("LOCAL_RANK", rank))
        torch.cuda.set_device(local_rank)
        config = dataclasses.replace(config, device=f"cuda:{local_rank}")
    if config.torch_threads is not None:
        torch.set_num_threads(config.torch_threads)
    torch.manual_seed(config.seed)
    model_config = config.model
    if config.base_checkpoint is not None:
        from policy_worker.checkpoint import read_checkpoint_config
        from policy_worker.config import model_config_from_json

        model_config = model_config_from_json(read_checkpoint_config(config.base_checkpoint)["model"])
        config = dataclasses.replace(config, model=model_config)
    dataset = EpisodeDataset.from_dirs(config.data_dirs, model_config)
    model, base_id = _build_model(config, dataset)
    model.to(config.device).train()
    if config.base_checkpoint is not None:
        frozen = model.encoder.visual_parameters() if config.freeze_visual_encoder else []
        if config.freeze_low_dim_encoder:
            visual = {id(p) for p in model.encoder.visual_parameters()}
            frozen += [p for p in model.encoder.parameters() if id(p) not in visual]
        for param in frozen:
            param.requires_grad_(False)
    ema = Ema(model, config.ema_max_decay)
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimizer_cls = torch.optim.AdamW if config.optimizer == "adamw" else torch.optim.Adam
    optimizer = optimizer_cls(trainable, lr=config.lr, weight_decay=config.weight_decay)
    per_rank = max(config.batch_size // world, 1)
    total = config.num_steps
    if config.epochs is not None:
        total = config.epochs * math.ceil(len(dataset) / config.batch_size)
    scheduler = get_scheduler(
        config.lr_schedule, optimizer, num_warmup_steps=config.warmup_steps, num_training_steps=total
    )
    output = Path(config.output_dir)
    state_path = output / TRAIN_STATE
    start = 0
    if config.resume and state_path.is_file():
        state = torch.load(state_path, map_location=config.device, weights_only=True)
        model.load_state_dict(state["model"])
        ema.model.load_state_dict(state["ema"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        start = int(state["step"])
        log.info("resuming %s at step %d of %d", output, start, total)
    sampler = BatchSampler(dataset, per_rank, config.seed, config.iwr, config.dr_setting, rank)
    wrapped: torch.nn.Module = model
    if world > 1:
        wrapped = DistributedDataParallel(model)
    writer = None
    if rank == 0:
        writer = LossLogWriter(output / LOSS_LOG_NAME, resume_after_step=start if start else None)
    losses: list[float] = []
    t0 = time.perf_counter()
    try:
        step_log = None if writer is None else _StepLog(writer, on_progress, start, total, per_rank * world)
        for step in range(start, total):
            batch = _to_tensors(dataset.batch(sampler.indices(step)), config.device)
            generator = torch.Generator(device=config.device).manual_seed(_seed(config.seed, rank, step, 1))
            model.train()
            loss = wrapped(batch, generator)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            lr = float(optimizer.param_groups[0]["lr"])  # the rate this step uses
            optimizer.step()
            scheduler.step()
            ema.update(model, step)
            losses.append(loss.item())
            if step_log is not None:
                step_log(step + 1, losses[-1], lr)
            if rank == 0 and (step + 1) % config.save_every_steps == 0 and step + 1 < total:
                _save_state(state_path, model, ema, optimizer, scheduler, step + 1)
    finally:
        if writer is not None:
            writer.close()
    elapsed = time.perf_counter() - t0
    if rank == 0:
        _save_state(state_path, model, ema, optimizer, scheduler, total)
        embeddings = embed_dataset(ema.model, dataset)
        knn = KnnUncertainty.build(embeddings, dataset.episode_of, config.knn, config.seed)
        d_i, d_r = dataset.pools(config.dr_setting)
        info = {
            "preset": config.preset,
            "steps": total,
            "seed": config.seed,
            "world_size": world,
            "batch_size": config.batch_size,
            "samples": len(dataset),
            "d_i": len(d_i),
            "d_r": len(d_r),
            "iwr": sampler.iwr,
            "dr_setting": config.dr_setting,
            "base_checkpoint_id": base_id,
            "final_loss": float(np.mean(losses[-20:])) if losses else None,
            "first_loss": losses[0] if losses and start == 0 else None,
            "samples_per_s": (total - start) * per_rank * world / elapsed if total > start else None,
            "knn": dataclasses.asdict(knn.calibration),
        }
        checkpoint_id = f"{config.policy_name}-{total}-{uuid.uuid4().hex[:8]}"
        save_checkpoint(
            output, ema.model, model_normalization(model), knn, checkpoint_id, config.policy_name, info
        )
    if world > 1:
        dist.barrier()
        if owns_group:
            dist.destroy_process_group()
    return TrainResult(output, ema.model, losses, rank, world)


def model_normalization(model: DiffusionPolicyModel) -> Normalization:
    def arr(t: torch.Tensor) -> npt.NDArray[np.float32]:
        return t.detach().cpu().numpy().astype(np.float64)

    return Normalization(
        RangeNormalizer(arr(model.low_centre), arr(model.low_half_range)),
        RangeNormalizer(arr(model.action_centre), arr(model.action_half_range)),
    )


def _save_state(path: Path, model: Any, ema: Ema, optimizer: Any, scheduler: Any, step: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {
        "model": model.state_dict(),
        "ema": ema.model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "step": step,
    }
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def fine_tune(
    base_checkpoint: Path,
    data_dirs: tuple[Path, ...],
    output_dir: Path,
    *,
    num_steps: int | None = None,
    epochs: int | None = None,
    dr_setting: str = "sim",
    seed: int = 0,
    on_progress: ProgressCallback | None = None,
    **overrides: Any,
) -> Path:
    """IWR fine-tuning from ``base_checkpoint`` on every round's episodes (paper's recipe).

    Without ``num_steps``/``epochs`` the preset's fine-tune epochs are used (150 sim / 500 real).
    ``on_progress`` is called after every gradient step (see :func:`train_policy`).
    """
    from policy_worker.checkpoint import read_checkpoint_config

    base_info = read_checkpoint_config(base_checkpoint).get("info", {})
    name = str(base_info.get("preset", "cpu-small"))
    values = fine_tune_values(name, base_checkpoint)  # the recipe, written once (policy_worker.config)
    if num_steps is not None:
        values["epochs"] = None  # an explicit step count wins over the recipe's epochs
    elif epochs is not None:
        values["epochs"] = epochs
    values.update(overrides)
    config = TrainConfig(
        data_dirs=tuple(Path(d) for d in data_dirs),
        output_dir=Path(output_dir),
        num_steps=num_steps or 1,
        seed=seed,
        dr_setting=dr_setting,
        **values,
    )
    return train_policy(config, on_progress)


def base_config(
    preset_name: str, data_dirs: tuple[Path, ...], output_dir: Path, **overrides: Any
) -> TrainConfig:
    """The base-training config of a preset (the paper's table), with ``overrides``."""
    values: dict[str, Any] = {
        "data_dirs": tuple(Path(d) for d in data_dirs),
        "output_dir": Path(output_dir),
        **base_training_values(preset_name),
    }
    values.update(overrides)
    return TrainConfig(**values)
