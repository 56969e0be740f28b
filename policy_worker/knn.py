"""kNN uncertainty over the policy's observation embeddings (numpy, faiss, hnswlib; torch-free).

The uncertainty of an observation is the Euclidean distance d_k from its embedding to the k-th
(k = 10) nearest training embedding, normalised to u_hat = clip((d_k - lo) / (hi - lo), 0, 1);
the confidence is C = 1 - u_hat.

Calibration (how lo and hi are chosen): a new observation's episode is never in the index, so
for up to ``calibration_samples`` training embeddings we compute the k-th NN distance to the
training embeddings of *other* episodes (leave-one-episode-out; with a single episode, leave
only the point itself out). lo and hi are the ``low_percentile`` (10) and ``high_percentile``
(99) of those distances: an observation as close to the data as 90 % of held-out training
observations gets C = 1, one farther than 99 % of them gets C = 0.

Search: exact (faiss ``IndexFlatL2``) up to ``exact_max_size`` embeddings, HNSW (hnswlib) above,
whose recall@k against exact search is measured at build time and stored with the calibration.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import faiss
import hnswlib
import numpy as np
import numpy.typing as npt

from policy_worker.config import KnnConfig
from policy_worker.errors import CheckpointError, DatasetError

Array = npt.NDArray[Any]
_EXTRA_NEIGHBOURS = 64  # first guess of how many same-episode neighbours to skip


@dataclass(frozen=True)
class Calibration:
    k: int
    low: float
    high: float
    kind: str  # "exact" | "hnsw"
    size: int
    dim: int
    recall: float | None  # measured recall@k of the HNSW index, None for exact
    method: str = "leave-one-episode-out k-NN distance percentiles"


class KnnUncertainty:
    """Distance to the k-th nearest training embedding, normalised with a ``Calibration``."""

    def __init__(self, embeddings: Array, calibration: Calibration, hnsw: Any | None = None) -> None:
        self.embeddings = np.ascontiguousarray(embeddings, dtype=np.float32)  # (N, F)
        self.calibration = calibration
        self.k = min(calibration.k, len(self.embeddings))
        self._hnsw = hnsw
        self._flat: Any = None
        if hnsw is None:
            self._flat = faiss.IndexFlatL2(self.embeddings.shape[1])
            self._flat.add(self.embeddings)

    @classmethod
    def build(cls, embeddings: Array, episode_ids: Array, config: KnnConfig, seed: int = 0) -> KnnUncertainty:
        """Index ``embeddings`` (N, F) and calibrate on them (``episode_ids`` (N,))."""
        data = np.ascontiguousarray(embeddings, dtype=np.float32)
        if data.ndim != 2 or len(data) < 2:
            raise DatasetError(f"need at least 2 embeddings of shape (N, F), got {data.shape}")
        k = min(config.k, len(data) - 1)
        flat = faiss.IndexFlatL2(data.shape[1])
        flat.add(data)
        rng = np.random.default_rng(seed)
        sample = rng.choice(len(data), size=min(config.calibration_samples, len(data)), replace=False)
        held_out = _held_out_kth(flat, data, np.asarray(episode_ids), sample, k)
        low, high = np.percentile(held_out, [config.low_percentile, config.high_percentile])
        high = max(float(high), float(low) + 1e-6)
        hnsw, recall, kind = None, None, "exact"
        if len(data) > config.exact_max_size:
            kind = "hnsw"
            hnsw = hnswlib.Index(space="l2", dim=data.shape[1])
            hnsw.init_index(
                len(data), ef_construction=config.hnsw_ef_construction, M=config.hnsw_m, random_seed=seed
            )
            hnsw.add_items(data, np.arange(len(data)))
            hnsw.set_ef(max(config.hnsw_ef_search, k))
            recall = measure_recall(hnsw, flat, data, k, config.recall_queries, rng)
        calibration = Calibration(k, float(low), high, kind, len(data), data.shape[1], recall)
        return cls(data, calibration, hnsw)

    def kth_distance(self, queries: Array) -> Array:
        """(B, F) -> (B,) Euclidean distance to the k-th nearest training embedding."""
        q = np.ascontiguousarray(np.atleast_2d(queries), dtype=np.float32)
        if self._hnsw is not None:
            _, d2 = self._hnsw.knn_query(q, k=self.k)
        else:
            d2, _ = self._flat.search(q, self.k)
        out: Array = np.sqrt(np.maximum(d2[:, -1], 0.0))
        return out

    def uncertainty(self, queries: Array) -> Array:
        """(B, F) -> (B,) u_hat in [0, 1]."""
        c = self.calibration
        return np.clip((self.kth_distance(queries) - c.low) / (c.high - c.low), 0.0, 1.0)

    def confidence(self, queries: Array) -> Array:
        return 1.0 - self.uncertainty(queries)

    def save(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        np.save(directory / "embeddings.npy", self.embeddings)
        if self._hnsw is not None:
            self._hnsw.save_index(str(directory / "hnsw.bin"))
        (directory / "calibration.json").write_text(json.dumps(self.calibration.__dict__, indent=2))

    @classmethod
    def load(cls, directory: Path, ef_search: int = 128) -> KnnUncertainty:
        try:
            calibration = Calibration(**json.loads((directory / "calibration.json").read_text()))
            embeddings = np.load(directory / "embeddings.npy")
        except (OSError, TypeError, ValueError) as exc:
            raise CheckpointError(f"bad kNN index in {directory}: {exc}") from exc
        hnsw = None
        if calibration.kind == "hnsw":
            hnsw = hnswlib.Index(space="l2", dim=embeddings.shape[1])
            hnsw.load_index(str(directory / "hnsw.bin"), max_elements=len(embeddings))
            hnsw.set_ef(max(ef_search, calibration.k))
        return cls(embeddings, calibration, hnsw)


def _held_out_kth(flat: Any, data: Array, episodes: Array, sample: Array, k: int) -> Array:
    """k-th NN distance of each sampled point to points of other episodes (or other points)."""
    single_episode = len(np.unique(episodes)) == 1
    out = np.empty(len(sample))
    pending = np.arange(len(sample))
    extra = _EXTRA_NEIGHBOURS if not single_episode else 1
    while len(pending):
        n_search = min(len(data), k + extra)
        d2, ids = flat.search(data[sample[pending]], n_search)
        if single_episode:
            keep = ids != sample[pending][:, None]
        else:
            keep = episodes[ids] != episodes[sample[pending]][:, None]
        keep &= ids >= 0
        found = keep.sum(axis=1) >= k
        last_try = n_search == len(data)  # not enough other-episode points: use the farthest kept
        for row in range(len(pending)):
            if found[row] or last_try:
                kept = d2[row][keep[row]] if keep[row].any() else d2[row]
                out[pending[row]] = np.sqrt(max(float(kept[min(k, len(kept)) - 1]), 0.0))
        if last_try:
            break
        pending = pending[~found]
        extra *= 4
    return out


def measure_recall(
    hnsw: Any, flat: Any, data: Array, k: int, n_queries: int, rng: np.random.Generator
) -> float:
    """recall@k of ``hnsw`` against exact search, on perturbed training points."""
    picks = rng.choice(len(data), size=min(n_queries, len(data)), replace=False)
    scale = float(data.std()) * 0.05
    queries = (data[picks] + rng.normal(0.0, scale, size=data[picks].shape)).astype(np.float32)
    _, exact = flat.search(queries, k)
    approx, _ = hnsw.knn_query(queries, k=k)
    hits = sum(len(set(a.tolist()) & set(e.tolist())) for a, e in zip(approx, exact, strict=True))
    return hits / (len(queries) * k)
