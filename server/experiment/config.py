"""Experiment configuration (frozen, validated) and the profiles: smoke, cpu, cpu-visual, paper.

``cameras`` are the simulation's rendered cameras: the demonstrations record them, and the
simulated stations of collection and evaluation render the cameras the checkpoint reads
(``server.experiment.sim_station``). A visual preset needs cameras and a low-dim one refuses
them, so images are never recorded for nothing nor missing.
"""

from __future__ import annotations

import json
import re
import tomllib
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Final

from policy_worker.config import PRESETS
from server.core.arbitration import MODE_FROM_NAME, TrainingTarget

PROFILE_NAMES: Final = ("smoke", "cpu", "cpu-visual", "paper")
CPU_CAMERAS: Final = ("agentview", "robot0_eye_in_hand")  # one external, one wrist
# The paper's simulation: two external cameras and one wrist camera at 128x128 (RoboCasa's left
# and right agent views there; robosuite's agentview and top-down birdview exist in every task).
PAPER_CAMERAS: Final = ("agentview", "birdview", "robot0_eye_in_hand")
OPERATOR_MODELS: Final = ("scripted", "population")  # server.experiment.collect builds them


class ExperimentConfigError(ValueError):
    """An experiment configuration that cannot run; the message lists valid choices."""


@dataclass(frozen=True)
class MethodSpec:
    """One data lineage: an arbitration mode and the training target it records."""

    name: str
    """Name of the lineage in reports and folders."""
    mode: str
    """Arbitration mode of its collection episodes."""
    training_target: str = TrainingTarget.BLENDED.value
    """Action recorded as the training target: blended or human."""

    def __post_init__(self) -> None:
        if self.mode not in MODE_FROM_NAME:
            valid = ", ".join(sorted(MODE_FROM_NAME))
            raise ExperimentConfigError(f"method {self.name!r}: unknown mode {self.mode!r}; valid: {valid}")
        targets = [t.value for t in TrainingTarget]
        if self.training_target not in targets:
            raise ExperimentConfigError(f"training_target must be one of {targets}")
        if not self.name or "/" in self.name:
            raise ExperimentConfigError(f"bad method name {self.name!r}")


def method_from_name(name: str) -> MethodSpec:
    """``blendagger``, ``hg_dagger``, any ablation mode, or ``human_action_targets``."""
    if name == "human_action_targets":
        return MethodSpec(name, "blendagger", TrainingTarget.HUMAN.value)
    return MethodSpec(name, name)


@dataclass(frozen=True)
class ExperimentConfig:
    """Everything one experiment needs. Sizes follow the paper under the ``paper`` profile."""

    task: str
    """Task name (lift, pick_place_can, door, cupboard_stowing)."""
    methods: tuple[MethodSpec, ...]
    """The lineages compared (blendagger experiment --methods sets them by name)."""
    rounds: int
    """DAgger rounds per method."""
    episodes_per_round: int
    """Collection episodes per round."""
    eval_rollouts: int
    """Autonomous evaluation rollouts per checkpoint."""
    n_demos: int
    """Scripted base demonstrations."""
    training_seeds: tuple[int, ...] = (0,)
    """Seeds of the base training and fine-tuning runs (one lineage each)."""
    operator_preset: str = "expert"
    """Simulated operator's profile (population: the group, expert or novice)."""
    operator_model: str = "scripted"
    """scripted (the demos' expert as operator) or population (operator model v2: seeded people)."""
    policy_preset: str = "cpu-small"
    """Policy preset (policy_worker.config.PRESETS)."""
    base_train_steps: int = 2000
    """Gradient steps of the base policy."""
    finetune_steps: int | None = None  # None: the preset's fine-tune epochs
    max_episode_ticks: int | None = None  # None: the task's own horizon (lift 300 ... cupboard 1200)
    eval_workers: int = 2
    """Evaluation processes run in parallel."""
    dr_setting: str = "sim"
    """D_R of IWR: sim (demos + autonomous segments) or real (demos only)."""
    seed: int = 0
    """Base of the seed plan (demos, collection and evaluation starts)."""
    batch_size: int | None = None  # None: the preset's
    train_device: str = "cpu"
    """Torch device of base training and fine-tuning (cpu, cuda, cuda:N); the Ray executor gives
    a cuda step one GPU."""
    cameras: tuple[str, ...] = ()
    """Rendered cameras recorded with every episode (needs a visual policy_preset); () = low-dim."""
    camera_size_px: int = 84
    """Height and width of the rendered camera images [px]."""
    profile: str = "custom"
    """Profile the sizes came from (smoke, cpu, cpu-visual, paper; custom otherwise)."""

    def __post_init__(self) -> None:
        if not self.methods:
            raise ExperimentConfigError("an experiment needs at least one method")
        names = [m.name for m in self.methods]
        if len(set(names)) != len(names):
            raise ExperimentConfigError(f"method names must be unique: {names}")
        for label, value in (
            ("rounds", self.rounds),
            ("episodes_per_round", self.episodes_per_round),
            ("eval_rollouts", self.eval_rollouts),
            ("n_demos", self.n_demos),
            ("base_train_steps", self.base_train_steps),
            ("eval_workers", self.eval_workers),
        ):
            if value < 1:
                raise ExperimentConfigError(f"{label} must be >= 1, got {value}")
        if self.max_episode_ticks is not None and self.max_episode_ticks < 1:
            raise ExperimentConfigError(f"max_episode_ticks must be >= 1, got {self.max_episode_ticks}")
        if not self.training_seeds:
            raise ExperimentConfigError("training_seeds must name at least one seed")
        if self.train_device != "cpu" and not re.fullmatch(r"cuda(:\d+)?", self.train_device):
            raise ExperimentConfigError(f"train_device must be cpu, cuda or cuda:N: {self.train_device!r}")
        if self.dr_setting not in ("sim", "real"):
            raise ExperimentConfigError("dr_setting must be 'sim' or 'real'")
        if self.operator_model not in OPERATOR_MODELS:
            raise ExperimentConfigError(f"operator_model must be one of {list(OPERATOR_MODELS)}")
        self._check_cameras()

    def _check_cameras(self) -> None:
        chosen = PRESETS.get(self.policy_preset)
        if chosen is None:
            valid = ", ".join(PRESETS)
            raise ExperimentConfigError(f"unknown policy_preset {self.policy_preset!r}; valid: {valid}")
        visual = chosen.model.image_keys != ()
        if visual and not self.cameras:
            raise ExperimentConfigError(
                f"policy_preset {self.policy_preset!r} reads camera images: set cameras "
                f"(e.g. --cameras {' '.join(CPU_CAMERAS)})"
            )
        if self.cameras and not visual:
            raise ExperimentConfigError(
                f"policy_preset {self.policy_preset!r} is low-dim and would ignore cameras "
                f"{list(self.cameras)}: use a visual preset (cpu-visual, paper-sim, paper-real) or no cameras"
            )
        if len(set(self.cameras)) != len(self.cameras) or any(not c or "/" in c for c in self.cameras):
            raise ExperimentConfigError(f"cameras must be distinct camera names, got {list(self.cameras)}")
        if self.camera_size_px < 8:
            raise ExperimentConfigError(f"camera_size_px must be >= 8, got {self.camera_size_px}")
        crop = chosen.model.crop_hw
        if self.cameras and crop is not None and self.camera_size_px < max(crop):
            raise ExperimentConfigError(
                f"policy_preset {self.policy_preset!r} crops {crop[0]}x{crop[1]} images: camera_size_px "
                f"must be >= {max(crop)}, got {self.camera_size_px}"
            )

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["methods"] = [asdict(m) for m in self.methods]
        data["training_seeds"] = list(self.training_seeds)
        data["cameras"] = list(self.cameras)
        if not self.cameras:  # as written before cameras existed, so those experiments resume
            del data["cameras"], data["camera_size_px"]
        if self.operator_model == "scripted":  # likewise for experiments from before operator_model
            del data["operator_model"]
        if self.train_device == "cpu":  # likewise for experiments from before train_device
            del data["train_device"]
        return data

    @staticmethod
    def from_json(data: dict[str, Any]) -> ExperimentConfig:
        data = dict(data)
        data["methods"] = tuple(
            MethodSpec(**m) if isinstance(m, dict) else method_from_name(str(m)) for m in data["methods"]
        )
        data["training_seeds"] = tuple(data.get("training_seeds", (0,)))
        data["cameras"] = tuple(data.get("cameras", ()))
        try:
            return ExperimentConfig(**data)
        except TypeError as exc:
            raise ExperimentConfigError(f"bad experiment config: {exc}") from exc


PAPER_METHODS: Final = ("blendagger", "hg_dagger")
ABLATION_METHODS: Final = (
    "without_uncertainty",
    "without_similarity",
    "without_magnitude",
    "only_uncertainty",
    "only_similarity",
    "only_magnitude",
    "fixed_alpha",
    "human_action_targets",
)


def methods_from_names(names: tuple[str, ...]) -> tuple[MethodSpec, ...]:
    return tuple(method_from_name(n) for n in names)


def profile(name: str, task: str = "lift", methods: tuple[str, ...] = PAPER_METHODS) -> ExperimentConfig:
    """The named profile for ``task``.

    * ``smoke``: the whole pipeline on tiny settings (a few minutes; run in CI).
    * ``cpu``: meaningful results on a 2-core machine in about two hours per task (low-dim).
    * ``cpu-visual``: the ``cpu`` sizes with the ``cpu-visual`` policy on two rendered 84x84
      cameras (agentview, wrist); rendering makes it several times slower than ``cpu``.
    * ``paper``: the paper's sizes (50 demos, 5 rounds, 10 episodes, 100 rollouts, 3 seeds) and
      its simulation policy: ``paper-sim`` on two external and one wrist camera at 128x128.
    """
    match name:
        case "smoke":
            return ExperimentConfig(
                task=task,
                methods=methods_from_names(methods),
                rounds=1,
                episodes_per_round=2,
                eval_rollouts=2,
                n_demos=3,
                base_train_steps=60,
                finetune_steps=20,
                max_episode_ticks=90,
                eval_workers=2,
                batch_size=16,
                profile="smoke",
            )
        case "cpu":
            return ExperimentConfig(
                task=task,
                methods=methods_from_names(methods),
                rounds=3,
                episodes_per_round=5,
                eval_rollouts=20,
                n_demos=20,
                base_train_steps=3000,
                finetune_steps=800,
                eval_workers=2,
                profile="cpu",
            )
        case "cpu-visual":
            return replace(
                profile("cpu", task, methods),
                policy_preset="cpu-visual",
                cameras=CPU_CAMERAS,
                camera_size_px=84,
                profile="cpu-visual",
            )
        case "paper":
            return ExperimentConfig(
                task=task,
                methods=methods_from_names(methods),
                rounds=5,
                episodes_per_round=10,
                eval_rollouts=100,
                n_demos=50,
                training_seeds=(0, 1, 2),
                base_train_steps=50_000,
                finetune_steps=None,
                eval_workers=8,
                policy_preset="paper-sim",
                cameras=PAPER_CAMERAS,
                camera_size_px=128,
                profile="paper",
            )
    raise ExperimentConfigError(f"unknown profile {name!r}; valid: {', '.join(PROFILE_NAMES)}")


def load_config(path: Path) -> ExperimentConfig:
    """A TOML or JSON file: either a full config, or ``profile = "cpu"`` plus overrides."""
    text = path.read_text()
    data: dict[str, Any] = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    if data.get("profile") in PROFILE_NAMES:
        base = profile(str(data.pop("profile")), str(data.pop("task", "lift")))
        if "methods" in data:
            methods = data["methods"]
            data["methods"] = tuple(
                MethodSpec(**m) if isinstance(m, dict) else method_from_name(str(m)) for m in methods
            )
        for key in ("training_seeds", "cameras"):
            if key in data:
                data[key] = tuple(data[key])
        try:
            return replace(base, **data)
        except TypeError as exc:
            raise ExperimentConfigError(f"bad override in {path}: {exc}") from exc
    return ExperimentConfig.from_json(data)


@dataclass(frozen=True)
class SeedPlan:
    """Disjoint seed ranges, so evaluation never sees a start used for demos or collection."""

    base: int = 0
    demo_offset: int = 0
    collection_offset: int = 100_000
    evaluation_offset: int = 900_000
    stride: int = 1_000  # per round

    def demo_seeds(self, n: int) -> list[int]:
        return [self.base + self.demo_offset + i for i in range(n)]

    def collection_seeds(self, round_index: int, n: int) -> list[int]:
        """The same starts for every method in a round (a paired comparison)."""
        if n > self.stride:
            raise ExperimentConfigError(f"at most {self.stride} episodes per round")
        start = self.base + self.collection_offset + round_index * self.stride
        return [start + i for i in range(n)]

    def evaluation_seeds(self, n: int) -> list[int]:
        """The same held-out starts for every checkpoint."""
        start = self.base + self.evaluation_offset
        return [start + i for i in range(n)]
