"""Where an experiment keeps its files under its output folder (one definition, shared by the runner
and the database records)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from server.experiment.config import MethodSpec


@dataclass(frozen=True)
class Paths:
    """The layout of an experiment folder: demos, base policy, then one folder per method and round."""

    root: Path

    @property
    def demos(self) -> Path:
        return self.root / "demos"

    @property
    def base_checkpoint(self) -> Path:
        return self.root / "base" / "checkpoint"

    @property
    def base_evaluation(self) -> Path:
        return self.root / "base" / "evaluation"

    def round_dir(self, method: MethodSpec, round_index: int) -> Path:
        return self.root / "methods" / method.name / f"round_{round_index}"

    def episodes(self, method: MethodSpec, round_index: int) -> Path:
        return self.round_dir(method, round_index) / "episodes"

    def checkpoint(self, method: MethodSpec, round_index: int, seed: int) -> Path:
        return self.round_dir(method, round_index) / f"seed_{seed}" / "checkpoint"

    def evaluation(self, method: MethodSpec, round_index: int, seed: int) -> Path:
        return self.round_dir(method, round_index) / f"seed_{seed}" / "evaluation"

    def lineage_data(self, method: MethodSpec, round_index: int) -> tuple[Path, ...]:
        """What fine-tuning round ``round_index`` of ``method`` trains on."""
        return (self.demos, *(self.episodes(method, r) for r in range(1, round_index + 1)))
