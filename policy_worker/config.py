"""Frozen configuration of the diffusion policy and its training, and the named presets.

Torch-free so the CLI can parse and validate arguments before importing torch. Presets follow
the paper's hyperparameter table (``paper-sim``, ``paper-real``: a ResNet-18 per camera, every
recorded (H, W, 3) key, 128x128 images cropped to 116 / 112) plus two for a 2-core CPU:
``cpu-small``, a low-dimensional U-Net that trains in minutes and infers a chunk in well under
50 ms, and ``cpu-visual``, the same U-Net on two 84x84 cameras through a ResNet-18 of a quarter
of the width (docs/results/benchmarks.md has its latency). What the table gives per robot
(proprioception and action sizes, the number of cameras, the image resolution) comes from the
recorded episodes, not from the preset.
"""

from __future__ import annotations

import dataclasses
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from policy_worker.errors import ConfigError

OPTIMIZERS: Final = ("adam", "adamw")
LR_SCHEDULES: Final = ("constant", "cosine", "constant_with_warmup")
DR_SETTINGS: Final = ("sim", "real")  # D_R = demos + autonomous segments | demos only
VALID_DEVICES: Final = "cpu, cuda, cuda:N"
_DEVICE_NAME: Final = re.compile(r"cpu|cuda(:\d+)?")


def check_device_name(name: str) -> str:
    """``name`` if it is ``cpu``, ``cuda`` or ``cuda:N``; ``ConfigError`` otherwise (torch-free:
    whether the device exists is ``policy_worker.device.torch_device``'s check)."""
    if not isinstance(name, str) or _DEVICE_NAME.fullmatch(name) is None:
        raise ConfigError(f"device {name!r} is not a torch device the policy runs on; valid: {VALID_DEVICES}")
    return name


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of the diffusion policy (Chi et al. 2023, CNN variant)."""

    obs_history: int = 2  # T_o
    horizon: int = 16  # T_p, actions per chunk
    n_action_steps: int = 8  # T_a, executed before replanning
    action_dim: int = 7
    """Length of the action vector."""
    down_dims: tuple[int, ...] = (64, 128)
    """Channels of the U-Net's levels."""
    kernel_size: int = 5
    """Temporal convolution kernel (odd)."""
    n_groups: int = 8  # GroupNorm groups in the U-Net
    step_embed_dim: int = 64
    """Size of the diffusion-step embedding."""
    low_dim_keys: tuple[str, ...] | None = None  # None: every 1-D observation key
    image_keys: tuple[str, ...] | None = ()  # None: every (H, W, 3) key; (): low-dim only
    low_dim_hidden: int = 128
    """Hidden width of the low-dim observation MLP."""
    low_dim_features: int = 64
    """Features the low-dim MLP outputs."""
    resnet_widths: tuple[int, int, int, int] = (64, 128, 256, 512)  # ResNet-18 stage widths
    crop_hw: tuple[int, int] | None = None  # random crop in training, centre crop at inference
    num_train_timesteps: int = 100
    """Diffusion steps in training."""
    num_inference_steps: int = 16
    """Denoising steps at inference."""

    def __post_init__(self) -> None:
        if self.obs_history < 1 or self.horizon < 1:
            raise ConfigError("obs_history and horizon must be >= 1")
        if not 1 <= self.n_action_steps <= self.horizon:
            raise ConfigError(f"n_action_steps must be in [1, horizon={self.horizon}]")
        if not self.down_dims or any(d % self.n_groups for d in self.down_dims):
            raise ConfigError(f"down_dims {self.down_dims} must be non-empty multiples of n_groups")
        if self.horizon % (2 ** (len(self.down_dims) - 1)):
            raise ConfigError("horizon must be divisible by 2 ** (len(down_dims) - 1)")
        if self.kernel_size % 2 == 0:
            raise ConfigError("kernel_size must be odd")
        if not 1 <= self.num_inference_steps <= self.num_train_timesteps:
            raise ConfigError("num_inference_steps must be in [1, num_train_timesteps]")
        if any(w % 8 for w in self.resnet_widths):
            raise ConfigError("resnet_widths must be multiples of 8 (GroupNorm)")
        if self.crop_hw is not None and (len(self.crop_hw) != 2 or min(self.crop_hw) < 1):
            raise ConfigError(f"crop_hw must be two sizes >= 1 [px], got {self.crop_hw}")


@dataclass(frozen=True)
class KnnConfig:
    """kNN uncertainty: distance to the k-th nearest training embedding, calibrated to [0, 1]."""

    k: int = 10
    """The k of the k-th nearest training embedding."""
    exact_max_size: int = 20_000  # above this, an HNSW index (faiss IndexHNSWFlat)
    low_percentile: float = 10.0  # of held-out-episode k-NN distances: u_hat = 0 below
    high_percentile: float = 99.0  # u_hat = 1 above
    calibration_samples: int = 2000
    """Held-out embeddings the percentiles are computed from."""
    hnsw_m: int = 32  # 16 left ~30 % of queries on clustered trajectories with a far 10th NN
    hnsw_ef_construction: int = 200
    """HNSW build-time candidate list size."""
    hnsw_ef_search: int = 128  # faiss: recall@10 1.000 at 1e5 from 64 up (bench/policy_bench.py)
    recall_queries: int = 200
    """Queries of the HNSW recall check."""

    def __post_init__(self) -> None:
        if self.k < 1:
            raise ConfigError("k must be >= 1")
        if not 0.0 <= self.low_percentile < self.high_percentile <= 100.0:
            raise ConfigError("need 0 <= low_percentile < high_percentile <= 100")


@dataclass(frozen=True)
class TrainConfig:
    """One training run: base training, or fine-tuning when ``base_checkpoint`` is set."""

    data_dirs: tuple[Path, ...]
    """Episode folders to train on (several: --data-dirs A B)."""
    output_dir: Path
    """Checkpoint folder to write."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """The policy's architecture (fine-tuning: the base checkpoint's)."""
    knn: KnnConfig = field(default_factory=KnnConfig)
    """kNN uncertainty and its calibration."""
    preset: str = "cpu-small"
    """Named model and training defaults (paper-sim, paper-real, cpu-small, cpu-visual)."""
    batch_size: int = 64  # global batch (split across DDP ranks)
    num_steps: int = 2000
    """Gradient steps (an explicit --num-steps clears the fine-tune recipe's epochs)."""
    epochs: int | None = None  # when set, overrides num_steps (epochs over the anchors)
    optimizer: str = "adamw"
    """adam or adamw."""
    lr: float = 1e-3
    """Learning rate."""
    lr_schedule: str = "constant_with_warmup"
    """constant, cosine or constant_with_warmup."""
    warmup_steps: int = 100
    """Warmup steps of the schedule."""
    weight_decay: float = 1e-6
    """AdamW weight decay."""
    ema_max_decay: float = 0.999
    """Largest decay of the weights' EMA, in [0, 1)."""
    seed: int = 0
    """Seed of sampling, noise and initialisation."""
    iwr: bool = False  # half of each batch from D_I, half from D_R
    dr_setting: str = "sim"
    """D_R of IWR: sim (demos + autonomous segments) or real (demos only)."""
    base_checkpoint: Path | None = None
    """Fine-tune from this checkpoint (IWR recipe; None: base training)."""
    freeze_visual_encoder: bool = True  # when fine-tuning
    # Also freeze the low-dim MLP when fine-tuning. Chi et al.'s policy feeds low-dim state to the
    # U-Net raw (no learned encoder), so the paper's frozen encoder is the whole observation
    # encoder; freezing ours keeps the base policy's embedding space, in which the kNN
    # uncertainty of every round is calibrated, and leaves the denoiser to adapt.
    freeze_low_dim_encoder: bool = True
    save_every_steps: int = 500  # resumable state
    resume: bool = False
    """Continue from <output_dir>/train_state.pt."""
    device: str = "cpu"
    """Torch device (cpu, cuda, cuda:N); training stops at once if it is absent."""
    torch_threads: int | None = None  # None: torch's default; 1 is fastest on a shared 2-core CPU
    progress: bool = True  # blendagger train: a console progress bar (policy_worker.progress)
    policy_name: str = "diffusion_policy"
    """Name the checkpoint reports to clients."""

    def __post_init__(self) -> None:
        if not self.data_dirs:
            raise ConfigError("data_dirs must name at least one episode directory")
        if self.optimizer not in OPTIMIZERS:
            raise ConfigError(f"optimizer {self.optimizer!r}; valid: {', '.join(OPTIMIZERS)}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"lr_schedule {self.lr_schedule!r}; valid: {', '.join(LR_SCHEDULES)}")
        if self.dr_setting not in DR_SETTINGS:
            raise ConfigError(f"dr_setting {self.dr_setting!r}; valid: {', '.join(DR_SETTINGS)}")
        if self.batch_size < 2 or self.num_steps < 1 or self.lr <= 0:
            raise ConfigError("batch_size must be >= 2, num_steps >= 1 and lr > 0")
        if self.epochs is not None and self.epochs < 1:
            raise ConfigError("epochs must be >= 1")
        if not 0.0 <= self.ema_max_decay < 1.0:
            raise ConfigError("ema_max_decay must be in [0, 1)")
        check_device_name(self.device)


@dataclass(frozen=True)
class Preset:
    """A named model plus the training defaults of the paper's table (base / fine-tune)."""

    model: ModelConfig
    base_optimizer: str
    base_lr: float
    base_schedule: str
    base_batch_size: int
    finetune_batch_size: int
    finetune_epochs: int
    finetune_lr: float = 1e-4  # AdamW, constant with warmup (both settings)


_PAPER_SIM_MODEL: Final = ModelConfig(
    obs_history=2,
    down_dims=(256, 512, 1024),
    step_embed_dim=128,
    image_keys=None,
    low_dim_features=64,
    crop_hw=(116, 116),
)
PRESETS: Final[dict[str, Preset]] = {
    "paper-sim": Preset(_PAPER_SIM_MODEL, "adam", 1e-4, "constant", 128, 512, 150),
    "paper-real": Preset(
        dataclasses.replace(_PAPER_SIM_MODEL, obs_history=3, crop_hw=(112, 112)),
        "adamw",
        5e-4,
        "cosine",
        512,
        512,
        500,
    ),
    "cpu-small": Preset(
        ModelConfig(obs_history=2, down_dims=(64, 128), step_embed_dim=64, image_keys=()),
        "adamw",
        1e-3,
        "constant_with_warmup",
        64,
        64,
        30,
    ),
    # Two 84x84 cameras through a narrow ResNet-18 (1/4 of its widths, ~0.7 M parameters each)
    # with robomimic's 76x76 crop for 84x84 images: trains and serves on a 2-core CPU.
    "cpu-visual": Preset(
        ModelConfig(
            obs_history=2,
            down_dims=(64, 128),
            step_embed_dim=64,
            image_keys=None,
            resnet_widths=(16, 32, 64, 128),
            crop_hw=(76, 76),
        ),
        "adamw",
        1e-3,
        "constant_with_warmup",
        32,
        32,
        30,
    ),
}


def preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)}") from None


def model_config_to_json(config: ModelConfig) -> dict[str, Any]:
    return dataclasses.asdict(config)


def model_config_from_json(data: dict[str, Any]) -> ModelConfig:
    fields = {f.name for f in dataclasses.fields(ModelConfig)}
    unknown = set(data) - fields
    if unknown:
        raise ConfigError(f"unknown model config fields {sorted(unknown)}")
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        kwargs[key] = tuple(value) if isinstance(value, list) else value
    return ModelConfig(**kwargs)


def read_json(path: Path) -> dict[str, Any]:
    data = json.loads(path.read_text())
    if not isinstance(data, dict):
        raise ConfigError(f"{path} does not hold a JSON object")
    return data


def base_training_values(preset_name: str) -> dict[str, Any]:
    """The ``TrainConfig`` fields a preset sets for base training (the paper's table)."""
    chosen = preset(preset_name)
    return {
        "model": chosen.model,
        "preset": preset_name,
        "batch_size": chosen.base_batch_size,
        "optimizer": chosen.base_optimizer,
        "lr": chosen.base_lr,
        "lr_schedule": chosen.base_schedule,
    }


def fine_tune_values(preset_name: str, base_checkpoint: Path) -> dict[str, Any]:
    """The ``TrainConfig`` fields of IWR fine-tuning from a base of preset ``preset_name``: the
    paper's recipe (AdamW, constant with warmup, the preset's fine-tune epochs and batch, frozen
    encoder, IWR). ``policy_worker.training.fine_tune`` follows the same recipe."""
    chosen = preset(preset_name)
    return {
        "preset": preset_name,
        "batch_size": chosen.finetune_batch_size,
        "epochs": chosen.finetune_epochs,
        "optimizer": "adamw",
        "lr": chosen.finetune_lr,
        "lr_schedule": "constant_with_warmup",
        "warmup_steps": 100,
        "iwr": True,
        "base_checkpoint": Path(base_checkpoint),
        "freeze_visual_encoder": True,
    }
