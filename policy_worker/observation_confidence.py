"""kNN confidence over a policy's own observation vectors, for policies that expose no embedding.

The diffusion policy's confidence (``policy_worker.local_policy``; the paper's Formulation) is
C = 1 - u_hat, where u_hat is the Euclidean distance from the policy's encoder embedding of the
current observation to its k-th (k = 10) nearest training embedding, normalised to [0, 1] with
bounds calibrated on the training data (``policy_worker.knn.KnnUncertainty``). A policy that
exposes no embedding (an openpi policy server, a LeRobot policy) gets the same computation on a
stand-in embedding: the concatenation of its low-dimensional (1-D) observation keys, each
dimension standardised with the training mean and standard deviation, so that a dimension in
metres and one in radians weigh alike. Index, calibration (leave-one-episode-out percentiles) and
u_hat normalisation are ``KnnUncertainty``'s, unchanged.

Fitted from training episodes (demos and collection episodes, never evaluation ones; holding
ticks left out, as the training anchors leave them out), saved as a directory::

    <dir>/observation_knn.json   keys, sizes, mean, std, format
    <dir>/knn/                   KnnUncertainty.save (embeddings, calibration, HNSW index)

Conventionally ``<checkpoint>/observation_knn`` (``DIRNAME``), beside the policy it describes.
Torch-free: a station process can load it.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from policy_worker.config import KnnConfig
from policy_worker.dataset import load_episodes
from policy_worker.errors import CheckpointError, ConfigError, DatasetError, ObservationError
from policy_worker.knn import KnnUncertainty
from server.core.episode_format import Episode

Array = npt.NDArray[Any]
DIRNAME: Final = "observation_knn"  # beside a checkpoint: <checkpoint>/observation_knn
FORMAT: Final = 1
_META: Final = "observation_knn.json"


@dataclass(frozen=True)
class ObservationConfidenceConfig:
    """Which observation keys make the vector, and the kNN settings (the paper's by default)."""

    keys: tuple[str, ...] | None = None
    """Low-dim observation keys to use, in this order; None: every 1-D key the episodes record."""
    knn: KnnConfig = field(default_factory=KnnConfig)
    min_std: float = 1e-6
    """A dimension whose training std is below this is centred but not scaled (constant in training)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.keys is not None and not self.keys:
            raise ConfigError("keys must name at least one observation key (or be None: every 1-D key)")
        if not self.min_std > 0.0:
            raise ConfigError(f"min_std must be > 0, got {self.min_std}")


class ObservationConfidence:
    """C = 1 - u_hat of the standardised low-dim observation vector (see the module docstring)."""

    def __init__(
        self,
        keys: tuple[str, ...],
        sizes: tuple[int, ...],
        mean: Array,
        std: Array,
        knn: KnnUncertainty,
    ) -> None:
        dim = int(sum(sizes))
        if len(keys) != len(sizes) or mean.shape != (dim,) or std.shape != (dim,):
            raise CheckpointError(f"observation kNN: keys {keys}, sizes {sizes}, mean/std not ({dim},)")
        if knn.embeddings.shape[1] != dim:
            raise CheckpointError(f"observation kNN index has dim {knn.embeddings.shape[1]}, keys need {dim}")
        self.keys = keys
        self.sizes = sizes
        self.mean = mean.astype(np.float64)
        self.std = std.astype(np.float64)
        self.knn = knn

    @classmethod
    def fit(
        cls, episodes: Sequence[Episode], config: ObservationConfidenceConfig | None = None
    ) -> ObservationConfidence:
        """Standardise and index the non-holding ticks of ``episodes`` (training data only)."""
        config = config or ObservationConfidenceConfig()
        if not episodes:
            raise DatasetError("no episodes to fit the observation kNN on")
        shapes = dict(episodes[0].header.observation_shapes)
        keys = config.keys or tuple(sorted(k for k, s in shapes.items() if len(s) == 1))
        if not keys:
            raise DatasetError(f"the episodes record no 1-D observation keys (recorded: {sorted(shapes)})")
        for key in keys:
            if key not in shapes:
                raise ConfigError(
                    f"observation key {key!r} not recorded; recorded: {', '.join(sorted(shapes))}"
                )
            if len(shapes[key]) != 1:
                raise ConfigError(f"observation key {key!r} has shape {shapes[key]}; only 1-D keys are used")
        sizes = tuple(int(shapes[k][0]) for k in keys)
        parts, episode_ids = [], []
        for number, episode in enumerate(episodes):
            for key, size in zip(keys, sizes, strict=True):
                if tuple(episode.header.observation_shapes.get(key, ())) != (size,):
                    raise DatasetError(
                        f"episode {episode.header.episode_id}: observation {key!r} is not ({size},)"
                    )
            keep = ~np.asarray(episode.columns["holding"], dtype=bool)
            rows = np.concatenate([np.asarray(episode.observation[k], np.float64) for k in keys], axis=1)
            parts.append(rows[keep])
            episode_ids.append(np.full(int(keep.sum()), number, dtype=np.int64))
        raw = np.concatenate(parts)
        if len(raw) < 2:
            raise DatasetError(
                f"need at least 2 non-holding ticks to fit the observation kNN, got {len(raw)}"
            )
        if not np.isfinite(raw).all():
            raise DatasetError("the training observations hold NaN or infinite values")
        mean = raw.mean(axis=0)
        std = raw.std(axis=0)
        std = np.where(std < config.min_std, 1.0, std)
        vectors = ((raw - mean) / std).astype(np.float32)
        knn = KnnUncertainty.build(vectors, np.concatenate(episode_ids), config.knn, config.seed)
        return cls(keys, sizes, mean, std, knn)

    @classmethod
    def from_dirs(
        cls, data_dirs: Iterable[Path], config: ObservationConfidenceConfig | None = None
    ) -> ObservationConfidence:
        """Fit on every demo and collection episode under ``data_dirs``."""
        return cls.fit(load_episodes(list(data_dirs)), config)

    @property
    def dim(self) -> int:
        return int(sum(self.sizes))

    def vector(self, observation: Mapping[str, Any]) -> Array:
        """One observation -> its standardised (1, D) float32 vector; ``ObservationError`` if unusable."""
        parts = []
        for key, size in zip(self.keys, self.sizes, strict=True):
            if key not in observation:
                raise ObservationError(
                    f"missing observation key {key!r}; the observation kNN needs {list(self.keys)}"
                )
            value = np.asarray(observation[key])
            if value.dtype.kind not in "fiub" or value.shape != (size,):
                raise ObservationError(
                    f"observation {key!r} must be numeric of shape ({size},), got {value.dtype} {value.shape}"
                )
            parts.append(value.astype(np.float64))
        flat = np.concatenate(parts)
        if not np.isfinite(flat).all():
            raise ObservationError("observation holds NaN or infinite values")
        out: Array = ((flat - self.mean) / self.std).astype(np.float32)[None]
        return out

    def distance(self, observation: Mapping[str, Any]) -> float:
        """The raw distance d_k to the k-th nearest training vector (u_hat normalises it with
        ``bounds``)."""
        return float(self.knn.kth_distance(self.vector(observation))[0])

    @property
    def bounds(self) -> tuple[float, float]:
        """(lo, hi) of u_hat = clip((d_k - lo) / (hi - lo), 0, 1)."""
        return (self.knn.calibration.low, self.knn.calibration.high)

    def uncertainty(self, observation: Mapping[str, Any]) -> float:
        """u_hat in [0, 1] of one observation."""
        return float(self.knn.uncertainty(self.vector(observation))[0])

    def confidence(self, observation: Mapping[str, Any]) -> float:
        """C = 1 - u_hat in [0, 1] of one observation."""
        return 1.0 - self.uncertainty(observation)

    def save(self, directory: Path) -> Path:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self.knn.save(directory / "knn")
        meta = {
            "format": FORMAT,
            "keys": list(self.keys),
            "sizes": list(self.sizes),
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
        }
        tmp = directory / f".{_META}.tmp"
        tmp.write_text(json.dumps(meta, indent=2))
        tmp.replace(directory / _META)  # written last: a reader that sees it sees the index
        return directory

    @classmethod
    def load(cls, directory: Path) -> ObservationConfidence:
        directory = Path(directory)
        try:
            meta = json.loads((directory / _META).read_text())
            if meta.get("format") != FORMAT:
                raise CheckpointError(
                    f"{directory}: observation kNN format {meta.get('format')!r}, expected {FORMAT}"
                )
            keys = tuple(str(k) for k in meta["keys"])
            sizes = tuple(int(n) for n in meta["sizes"])
            mean, std = np.asarray(meta["mean"], np.float64), np.asarray(meta["std"], np.float64)
        except (OSError, KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"bad observation kNN in {directory}: {exc}") from exc
        return cls(keys, sizes, mean, std, KnnUncertainty.load(directory / "knn"))


def beside(checkpoint: Path) -> Path:
    """The conventional directory of a checkpoint's observation kNN."""
    return Path(checkpoint) / DIRNAME
