"""kNN uncertainty: calibration, exact and HNSW search, save/load."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from policy_worker.config import KnnConfig
from policy_worker.errors import CheckpointError
from policy_worker.knn import KnnUncertainty


def _clusters(
    n_episodes: int, per_episode: int, dim: int, seed: int = 0
) -> tuple[npt.NDArray[Any], npt.NDArray[Any]]:
    """Smooth random-walk 'episodes' inside the unit cube."""
    rng = np.random.default_rng(seed)
    points, ids = [], []
    for e in range(n_episodes):
        walk = rng.uniform(0.0, 1.0, dim) + np.cumsum(rng.normal(0, 0.02, (per_episode, dim)), axis=0)
        points.append(walk)
        ids.append(np.full(per_episode, e))
    return np.concatenate(points).astype(np.float32), np.concatenate(ids)


def test_training_points_confident_far_points_not(tmp_path: Path) -> None:
    data, ids = _clusters(30, 50, 8)
    knn = KnnUncertainty.build(data, ids, KnnConfig())
    assert knn.calibration.kind == "exact"
    train_conf = knn.confidence(data[::7])
    assert float(np.median(train_conf)) > 0.9
    far = data[:50] + 10.0  # far outside the training cloud
    np.testing.assert_array_equal(knn.confidence(far), 0.0)
    assert np.all((knn.confidence(data) >= 0.0) & (knn.confidence(data) <= 1.0))
    # monotone: moving away from the data lowers confidence
    direction = np.ones(8, dtype=np.float32) / np.sqrt(8)
    confs = [float(knn.confidence(data[:1] + s * direction)[0]) for s in (0.0, 0.5, 1.0, 2.0, 4.0)]
    assert all(a >= b for a, b in itertools.pairwise(confs))
    knn.save(tmp_path / "knn")
    loaded = KnnUncertainty.load(tmp_path / "knn")
    np.testing.assert_allclose(loaded.confidence(data[:20]), knn.confidence(data[:20]))


def test_hnsw_above_threshold_with_measured_recall(tmp_path: Path) -> None:
    data, ids = _clusters(40, 100, 16, seed=1)
    knn = KnnUncertainty.build(data, ids, KnnConfig(exact_max_size=1000, calibration_samples=300))
    calibration = knn.calibration
    assert calibration.kind == "hnsw"
    assert calibration.recall is not None and calibration.recall > 0.95
    exact = KnnUncertainty(data, calibration)  # same calibration, exact search
    queries = data[::13] + 0.01
    approx_d, exact_d = knn.kth_distance(queries), exact.kth_distance(queries)
    assert np.all(approx_d >= exact_d - 1e-4)  # an approximate k-th neighbour is never nearer
    assert np.mean(np.isclose(approx_d, exact_d, rtol=0.05)) > 0.95  # (HNSW builds in threads)
    knn.save(tmp_path / "knn")
    assert (tmp_path / "knn" / "hnsw.faiss").is_file()
    loaded = KnnUncertainty.load(tmp_path / "knn")
    np.testing.assert_allclose(loaded.kth_distance(queries), knn.kth_distance(queries), rtol=1e-6)
    # A checkpoint from before faiss's HNSW (an hnswlib hnsw.bin) loads and searches exactly.
    (tmp_path / "knn" / "hnsw.faiss").rename(tmp_path / "knn" / "hnsw.bin")
    legacy = KnnUncertainty.load(tmp_path / "knn")
    np.testing.assert_allclose(legacy.kth_distance(queries), exact_d, rtol=1e-5)


def test_an_hnsw_index_that_does_not_match_its_embeddings_is_refused(tmp_path: Path) -> None:
    data, ids = _clusters(20, 60, 8, seed=2)
    knn = KnnUncertainty.build(data, ids, KnnConfig(exact_max_size=500, calibration_samples=100))
    knn.save(tmp_path / "knn")
    np.save(tmp_path / "knn" / "embeddings.npy", data[:-5])
    with pytest.raises(CheckpointError, match="does not match"):
        KnnUncertainty.load(tmp_path / "knn")
    (tmp_path / "knn" / "hnsw.faiss").write_bytes(b"not an index")
    with pytest.raises(CheckpointError, match="bad kNN index"):
        KnnUncertainty.load(tmp_path / "knn")
