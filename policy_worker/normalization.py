"""Per-dimension min-max normalisation to [-1, 1], stored with every checkpoint (numpy only)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from policy_worker.errors import CheckpointError

Array = npt.NDArray[Any]
_MIN_HALF_RANGE = 1e-4  # a constant dimension is only centred, never blown up


@dataclass(frozen=True)
class RangeNormalizer:
    """x_n = (x - centre) / half_range, per dimension; ``half_range`` is 1 for constant dims."""

    centre: Array  # (D,)
    half_range: Array  # (D,)

    @classmethod
    def fit(cls, data: Array) -> RangeNormalizer:
        """``data`` (N, D) -> a normaliser mapping each dimension's [min, max] to [-1, 1]."""
        flat = np.asarray(data, dtype=np.float64).reshape(-1, data.shape[-1])
        if flat.shape[0] == 0:
            return cls(np.zeros(flat.shape[1]), np.ones(flat.shape[1]))
        low, high = flat.min(axis=0), flat.max(axis=0)
        half = (high - low) / 2.0
        half = np.where(half < _MIN_HALF_RANGE, 1.0, half)
        return cls((high + low) / 2.0, half)

    def normalize(self, x: Array) -> Array:
        out: Array = ((x - self.centre) / self.half_range).astype(np.float32)
        return out

    def unnormalize(self, x: Array) -> Array:
        return x * self.half_range + self.centre


@dataclass(frozen=True)
class Normalization:
    low_dim: RangeNormalizer
    action: RangeNormalizer

    def save(self, path: Path) -> None:
        with open(path, "wb") as file:  # a file object: np.savez appends no suffix
            self._savez(file)

    def _savez(self, file: Any) -> None:
        np.savez(
            file,
            low_dim_centre=self.low_dim.centre,
            low_dim_half_range=self.low_dim.half_range,
            action_centre=self.action.centre,
            action_half_range=self.action.half_range,
        )

    @classmethod
    def load(cls, path: Path) -> Normalization:
        try:
            with np.load(path) as data:
                return cls(
                    RangeNormalizer(data["low_dim_centre"], data["low_dim_half_range"]),
                    RangeNormalizer(data["action_centre"], data["action_half_range"]),
                )
        except (OSError, KeyError) as exc:
            raise CheckpointError(f"bad normalisation file {path}: {exc}") from exc
