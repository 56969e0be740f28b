"""kNN uncertainty over the policy's observation embeddings (numpy and faiss; torch-free).

The uncertainty of an observation is the Euclidean distance d_k from its embedding to the k-th
(k = 10) nearest training embedding, normalised to u_hat = clip((d_k - lo) / (hi - lo), 0, 1);
the confidence is C = 1 - u_hat.

Calibration (how lo and hi are chosen): a new observation's episode is never in the index, so
for up to ``calibration_samples`` training embeddings we compute the k-th NN distance to the
training embeddings of *other* episodes (leave-one-episode-out; with a single episode, leave
only the point itself out). lo and hi are the ``low_percentile`` (10) and ``high_percentile``
(99) of those distances: an observation as close to the data as 90 % of held-out training
observations gets C = 1, one farther than 99 % of them gets C = 0.

Search: exact (faiss ``IndexFlatL2``) up to ``exact_max_size`` embeddings, faiss's HNSW
(``IndexHNSWFlat``) above, whose recall@k against exact search is measured at build time and
stored with the calibration. faiss replaced hnswlib (no release since 2023): with the same
M = 32, efConstruction = 200 on 1e5 x 512 trajectory embeddings, faiss reached recall@10 1.000 at
efSearch 64-256 where hnswlib reached 0.963-0.975 (bench/policy_bench.py, docs/results/benchmarks.md).
Checkpoints written with an hnswlib index (``hnsw.bin``) still load: their embeddings are searched
exactly, with a warning, until the index is rebuilt.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import faiss
import numpy as np
import numpy.typing as npt

from policy_worker.config import KnnConfig
from policy_worker.errors import CheckpointError, DatasetError

Array = npt.NDArray[Any]
log = logging.getLogger(__name__)
HNSW_INDEX_FILE = "hnsw.faiss"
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
            hnsw = hnsw_index(data, config.hnsw_m, config.hnsw_ef_construction, seed)
            hnsw.hnsw.efSearch = max(config.hnsw_ef_search, k)
            recall = measure_recall(hnsw, flat, data, k, config.recall_queries, rng)
        calibration = Calibration(k, float(low), high, kind, len(data), data.shape[1], recall)
        return cls(data, calibration, hnsw)

    def kth_distance(self, queries: Array) -> Array:
        """(B, F) -> (B,) Euclidean distance to the k-th nearest training embedding."""
        q = np.ascontiguousarray(np.atleast_2d(queries), dtype=np.float32)
        d2, _ = (self._hnsw if self._hnsw is not None else self._flat).search(q, self.k)
        out: Array = np.sqrt(np.maximum(d2[:, -1], 0.0))
        return out

    @property
    def bounds(self) -> tuple[float, float]:
        """(lo, hi): the k-th NN distances that map to u_hat = 0 and u_hat = 1."""
        return self.calibration.low, self.calibration.high

    def normalise(self, distances: Array) -> Array:
        """(B,) k-th NN distances -> (B,) u_hat = clip((d - lo) / (hi - lo), 0, 1)."""
        c = self.calibration
        return np.clip((np.asarray(distances, dtype=np.float64) - c.low) / (c.high - c.low), 0.0, 1.0)

    def uncertainty(self, queries: Array) -> Array:
        """(B, F) -> (B,) u_hat in [0, 1]."""
        return self.normalise(self.kth_distance(queries))

    def confidence(self, queries: Array) -> Array:
        return 1.0 - self.uncertainty(queries)

    def save(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        np.save(directory / "embeddings.npy", self.embeddings)
        if self._hnsw is not None:
            faiss.write_index(self._hnsw, str(directory / HNSW_INDEX_FILE))
        (directory / "calibration.json").write_text(json.dumps(self.calibration.__dict__, indent=2))

    @classmethod
    def load(cls, directory: Path, ef_search: int = 128) -> KnnUncertainty:
        try:
            calibration = Calibration(**json.loads((directory / "calibration.json").read_text()))
            embeddings = np.load(directory / "embeddings.npy")
        except (OSError, TypeError, ValueError) as exc:
            raise CheckpointError(f"bad kNN index in {directory}: {exc}") from exc
        hnsw: Any = None
        if calibration.kind == "hnsw":
            path = directory / HNSW_INDEX_FILE
            if path.exists():
                try:
                    hnsw = faiss.read_index(str(path))
                except RuntimeError as exc:
                    raise CheckpointError(f"bad kNN index {path}: {exc}") from exc
                if hnsw.ntotal != len(embeddings) or hnsw.d != embeddings.shape[1]:
                    raise CheckpointError(f"kNN index {path} does not match embeddings.npy")
                hnsw.hnsw.efSearch = max(ef_search, calibration.k)
            else:  # written with hnswlib (before faiss's HNSW): exact search gives the same answers
                log.warning("%s has no %s (an hnswlib index): searching exactly", directory, HNSW_INDEX_FILE)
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


def hnsw_index(data: Array, m: int, ef_construction: int, seed: int = 0) -> Any:
    """A faiss ``IndexHNSWFlat`` over ``data`` (N, F); built with faiss's OpenMP threads.

    faiss's HNSW build takes no seed (level assignment uses a fixed internal one), so ``seed``
    only documents intent: the same data gives the same graph.
    """
    del seed
    index = faiss.IndexHNSWFlat(data.shape[1], m)
    index.hnsw.efConstruction = ef_construction
    index.add(np.ascontiguousarray(data, dtype=np.float32))
    return index


def measure_recall(
    hnsw: Any, flat: Any, data: Array, k: int, n_queries: int, rng: np.random.Generator
) -> float:
    """recall@k of ``hnsw`` against exact search, on perturbed training points."""
    picks = rng.choice(len(data), size=min(n_queries, len(data)), replace=False)
    scale = float(data.std()) * 0.05
    queries = (data[picks] + rng.normal(0.0, scale, size=data[picks].shape)).astype(np.float32)
    _, exact = flat.search(queries, k)
    _, approx = hnsw.search(queries, k)
    hits = sum(len(set(a.tolist()) & set(e.tolist())) for a, e in zip(approx, exact, strict=True))
    return hits / (len(queries) * k)
