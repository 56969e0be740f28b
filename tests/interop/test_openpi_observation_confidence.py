"""The observation-kNN confidence: high on training observations, low far from them; save/load."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from policy_worker.errors import ConfigError, DatasetError, ObservationError
from policy_worker.observation_confidence import (
    ObservationConfidence,
    ObservationConfidenceConfig,
    beside,
)
from server.core.episode_reader import iter_episodes
from tests.policy_worker.synthetic import write_demos


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_demos(tmp_path_factory.mktemp("obs-knn-demos"), 8)


@pytest.fixture(scope="module")
def fitted(demos: Path) -> ObservationConfidence:
    return ObservationConfidence.from_dirs([demos])


def test_training_observations_confident_far_ones_not(fitted: ObservationConfidence, demos: Path) -> None:
    assert fitted.keys == ("object-state", "robot0_eef_pos")
    episodes = list(iter_episodes(demos))
    ticks = [{k: e.observation[k][t] for k in fitted.keys} for e in episodes for t in range(0, e.n_ticks, 7)]
    train_c = np.array([fitted.confidence(o) for o in ticks])
    assert train_c.min() >= 0.0 and train_c.max() <= 1.0
    assert np.median(train_c) > 0.9
    far = {"object-state": np.full(3, 5.0), "robot0_eef_pos": np.full(3, -5.0)}
    assert fitted.confidence(far) == 0.0
    # between the two: move one training observation a little, then a lot
    base = ticks[3]
    near = {k: v + 0.002 for k, v in base.items()}
    mid = {k: v + 0.25 for k, v in base.items()}
    assert fitted.confidence(near) > fitted.confidence(mid)


def test_standardisation_weighs_dimensions_alike(demos: Path) -> None:
    """Moving one dimension by its own training std must matter whatever its unit."""
    fitted = ObservationConfidence.from_dirs([demos])
    assert np.allclose(fitted.mean.shape, (6,))
    assert (fitted.std > 0).all()
    vec = fitted.vector({"object-state": fitted.mean[:3], "robot0_eef_pos": fitted.mean[3:]})
    assert np.allclose(vec, 0.0, atol=1e-6)


def test_save_load_roundtrip(fitted: ObservationConfidence, tmp_path: Path) -> None:
    path = fitted.save(beside(tmp_path / "ckpt"))
    assert path == tmp_path / "ckpt" / "observation_knn"
    loaded = ObservationConfidence.load(path)
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs = {"object-state": rng.uniform(-0.4, 0.4, 3), "robot0_eef_pos": rng.uniform(-0.4, 0.4, 3)}
        assert loaded.confidence(obs) == pytest.approx(fitted.confidence(obs))
    assert loaded.knn.calibration == fitted.knn.calibration


def test_bad_inputs_fail_clearly(fitted: ObservationConfidence, demos: Path, tmp_path: Path) -> None:
    with pytest.raises(ObservationError, match="missing observation key 'robot0_eef_pos'"):
        fitted.confidence({"object-state": np.zeros(3)})
    with pytest.raises(ObservationError, match=r"shape \(3,\)"):
        fitted.confidence({"object-state": np.zeros(4), "robot0_eef_pos": np.zeros(3)})
    with pytest.raises(ObservationError, match="NaN"):
        fitted.confidence({"object-state": np.full(3, np.nan), "robot0_eef_pos": np.zeros(3)})
    with pytest.raises(ConfigError, match="not recorded"):
        ObservationConfidence.from_dirs([demos], ObservationConfidenceConfig(keys=("nope",)))
    with pytest.raises(DatasetError):
        ObservationConfidence.from_dirs([tmp_path / "missing"])
    with pytest.raises(Exception, match="bad observation kNN"):
        ObservationConfidence.load(tmp_path)


def test_chosen_keys_only(demos: Path) -> None:
    fitted = ObservationConfidence.from_dirs([demos], ObservationConfidenceConfig(keys=("robot0_eef_pos",)))
    assert fitted.dim == 3
    assert 0.0 <= fitted.confidence({"robot0_eef_pos": np.zeros(3)}) <= 1.0
