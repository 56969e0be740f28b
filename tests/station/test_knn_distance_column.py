"""The raw k-th-neighbour distance travels from the policy's kNN index, over the wire, into the
episode's ``knn_distance`` / ``knn_bounds`` columns, and the recording replays faithfully."""

from __future__ import annotations

import socket
from pathlib import Path

import numpy as np
import pytest

from server.analysis.replay import LinearConfidence, replay_episode
from server.core import protocol as p
from server.core.arbitration import ArbitrationConfig, mode_from_name
from server.core.episode_reader import read_episode
from tests.analysis.replay_fixtures import record_episode, tiny_checkpoint

KEY = "knn-distance-key-0123456789"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import torch

    torch.set_num_threads(1)
    return tiny_checkpoint(tmp_path_factory.mktemp("tiny"))


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _check_columns(path: Path, low: float, high: float) -> None:
    episode = read_episode(path)
    cols = episode.columns
    policy = cols["policy_available"]
    assert policy.all()
    d = cols["knn_distance"]
    assert np.isfinite(d).all() and (d >= 0).all() and np.unique(d).size > 1
    np.testing.assert_array_equal(cols["knn_bounds"], np.tile([low, high], (episode.n_ticks, 1)))
    # C is the worker's normalisation of the recorded distance, exactly
    np.testing.assert_array_equal(cols["confidence"], 1.0 - np.clip((d - low) / (high - low), 0.0, 1.0))
    # and the recording replays faithfully, with C as recorded or re-derived from the distance
    for mapping in (None, LinearConfidence(low, high)):
        replayed = replay_episode(episode, mode_from_name(episode.header.mode), ArbitrationConfig(), mapping)
        np.testing.assert_array_equal(replayed.alpha, cols["alpha"])
        np.testing.assert_array_equal(replayed.blended, cols["blended_action"])


def test_an_in_process_policy_records_its_knn_distance(checkpoint: Path, tmp_path: Path) -> None:
    from policy_worker.local_policy import LocalDiffusionPolicy

    policy = LocalDiffusionPolicy.from_checkpoint(checkpoint)
    low, high = policy.checkpoint.knn.bounds
    for mode in ("blendagger", "hg_dagger"):
        _check_columns(record_episode(tmp_path, policy, f"local-{mode}", mode=mode), low, high)


def test_the_worker_sends_the_distance_to_a_remote_policy(checkpoint: Path, tmp_path: Path) -> None:
    from policy_worker.client import RemotePolicy
    from policy_worker.knn import KnnUncertainty
    from policy_worker.worker import PolicyWorker, WorkerThread
    from policy_worker.worker_config import WorkerConfig

    low, high = KnnUncertainty.load(checkpoint / "knn").bounds
    port = _free_port()
    policy = RemotePolicy(f"ws://127.0.0.1:{port}", api_key=KEY, timeout_s=30.0, connect_timeout_s=5.0)
    with WorkerThread(PolicyWorker(WorkerConfig(checkpoint, port=port, api_key=KEY))):
        try:
            _check_columns(record_episode(tmp_path, policy, "remote"), low, high)
        finally:
            policy.close()


def test_the_reply_fields_are_optional_on_the_wire() -> None:
    actions = np.zeros((4, 7))
    new = p.InferReply(1, actions, 0.25, 0.75, {}, "ck", knn_distance=1.5, knn_bounds=(1.0, 2.0))
    decoded = p.decode(p.encode(new))
    assert isinstance(decoded, p.InferReply)
    assert (decoded.knn_distance, decoded.knn_bounds) == (1.5, (1.0, 2.0))
    old = p.decode(p.encode(p.InferReply(1, actions, 0.25, 0.75, {}, "ck")))  # an older worker's reply
    assert isinstance(old, p.InferReply) and old.knn_distance is None and old.knn_bounds is None
    payload = p.unpackb(p.encode(new))
    assert isinstance(payload, dict)
    payload["knn_bounds"] = [1.0]
    with pytest.raises(p.InvalidField, match="knn_bounds must have 2 items"):
        p.decode_payload(payload)
