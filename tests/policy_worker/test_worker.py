"""The policy server and its client: protocol, hot reload, robustness, API key, typed errors."""

from __future__ import annotations

import json
import os
import threading
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from websockets.sync.client import connect
from websockets.sync.server import serve as sync_serve

from policy_worker.client import RemotePolicy
from policy_worker.errors import PolicyConnectionError, PolicyTimeout, RemotePolicyError
from policy_worker.worker import PolicyWorker, WorkerConfig, WorkerThread
from server.core import protocol as p
from server.core.policy import Observation


def _obs(t: int = 2) -> dict[str, npt.NDArray[Any]]:
    return {"robot0_eef_pos": np.zeros((t, 3)), "object-state": np.full((t, 3), 0.1)}


@pytest.fixture(scope="module")
def worker(quick_checkpoints: tuple[Path, Path]) -> Iterator[WorkerThread]:
    config = WorkerConfig(quick_checkpoints[0], port=0, allow_unauthenticated=True)
    with WorkerThread(PolicyWorker(config)) as running:
        yield running


def _raw(url: str) -> tuple[object, p.ServerMetadata]:
    conn = connect(url, compression=None)
    return conn, p.decode_as(p.ServerMetadata, conn.recv(timeout=10))  # type: ignore[arg-type]


def test_metadata_infer_confidence_reset(worker: WorkerThread) -> None:
    with RemotePolicy(worker.url, timeout_s=10) as policy:
        spec = policy.spec
        assert (spec.action_dim, spec.horizon, spec.n_action_steps, spec.obs_history) == (7, 16, 8, 2)
        assert spec.observation_shapes == {"object-state": (3,), "robot0_eef_pos": (3,)}
        history: list[Observation] = [{k: v[i] for k, v in _obs().items()} for i in range(2)]
        chunk = policy.infer(history)
        assert chunk.actions.shape == (16, 7) and np.all(np.abs(chunk.actions) <= 1.0)
        assert 0.0 <= chunk.confidence <= 1.0
        assert chunk.checkpoint_id == spec.checkpoint_id
        assert {"denoise_ms", "knn_ms", "server_ms", "roundtrip_ms"} <= set(chunk.timings_ms)
        assert policy.infer(history[-1:]).actions.shape == (16, 7)  # short history is padded
        assert 0.0 <= policy.confidence(history[-1]) <= 1.0
        policy.reset()


def test_wrong_shapes_get_typed_errors_and_the_connection_stays(
    worker: WorkerThread, quick_checkpoints: tuple[Path, Path]
) -> None:
    with RemotePolicy(worker.url, timeout_s=10) as policy:
        with pytest.raises(RemotePolicyError) as info:
            policy.infer_stacked({"robot0_eef_pos": np.zeros((2, 4)), "object-state": np.zeros((2, 3))})
        assert info.value.code == "invalid_field"
        with pytest.raises(RemotePolicyError, match="missing observation key"):
            policy.confidence({"robot0_eef_pos": np.zeros(3)})
        with pytest.raises(RemotePolicyError) as info:
            policy.load(str(quick_checkpoints[0].parent / "no-such-checkpoint"))  # under the root
        assert info.value.code == "bad_request"
        with pytest.raises(RemotePolicyError) as info:
            policy.load("/no/such/checkpoint")  # outside the worker's checkpoint roots
        assert info.value.code == "forbidden"
        assert policy.infer_stacked(_obs()).actions.shape == (16, 7)  # same connection still works


def test_garbage_frames_are_answered_and_survived(worker: WorkerThread) -> None:
    conn, _ = _raw(worker.url)
    frames: list[tuple[bytes | str, str]] = [
        (b"\xc1\xc1 not msgpack", "malformed_frame"),
        ("a text frame", "malformed_frame"),
        (p.packb([1, 2, 3]), "malformed_frame"),
        (p.packb({"type": "launch_missiles", "v": p.PROTOCOL_VERSION}), "unknown_message_type"),
        (p.packb({"type": "infer", "v": 99}), "version_mismatch"),
        (p.packb({"type": "infer", "v": p.PROTOCOL_VERSION, "request_id": "x"}), "invalid_field"),
        (p.encode(p.Ack(5)), "unknown_message_type"),
    ]
    for frame, code in frames:
        conn.send(frame)  # type: ignore[attr-defined]
        reply = p.decode(conn.recv(timeout=10))  # type: ignore[attr-defined]
        assert isinstance(reply, p.ErrorMessage) and reply.code.value == code, (frame, reply)
        assert not reply.fatal
    conn.send(p.encode(p.InferRequest(1, _obs())))  # type: ignore[attr-defined]
    assert isinstance(p.decode(conn.recv(timeout=10)), p.InferReply)  # type: ignore[attr-defined]
    conn.close()  # type: ignore[attr-defined]


def test_client_disconnecting_mid_request(worker: WorkerThread) -> None:
    for i in range(5):
        conn, _ = _raw(worker.url)
        conn.send(p.encode(p.InferRequest(i, _obs())))  # type: ignore[attr-defined]
        conn.close()  # type: ignore[attr-defined]
    with RemotePolicy(worker.url, timeout_s=10) as policy:
        assert policy.infer_stacked(_obs()).actions.shape == (16, 7)


def test_several_clients_at_once(worker: WorkerThread) -> None:
    results: list[int] = []

    def client() -> None:
        with RemotePolicy(worker.url, timeout_s=30) as policy:
            for _ in range(3):
                results.append(policy.infer_stacked(_obs()).actions.shape[0])

    threads = [threading.Thread(target=client) for _ in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    assert results == [16] * 9


def test_openpi_style_frames(worker: WorkerThread) -> None:
    conn, _ = _raw(worker.url)
    conn.send(p.packb({"robot0_eef_pos": np.zeros(3), "object-state": np.zeros(3)}))  # type: ignore[attr-defined]
    reply = p.unpackb(conn.recv(timeout=10))  # type: ignore[attr-defined]
    assert isinstance(reply, dict)
    assert reply["actions"].shape == (16, 7) and "infer_ms" in reply["server_timing"]
    conn.close()  # type: ignore[attr-defined]


def test_healthz(worker: WorkerThread) -> None:
    with urllib.request.urlopen(f"http://127.0.0.1:{worker.worker.port}/healthz", timeout=10) as response:
        assert response.status == 200
        body = json.loads(response.read())
    assert body["status"] == "ok" and body["pid"] == os.getpid()  # up checks it started this worker


def test_hot_reload_while_a_client_is_connected(quick_checkpoints: tuple[Path, Path]) -> None:
    first, second = quick_checkpoints
    config = WorkerConfig(
        first, port=0, allow_unauthenticated=True, checkpoint_roots=(first.parent, second.parent)
    )
    with (
        WorkerThread(PolicyWorker(config)) as running,
        RemotePolicy(running.url, timeout_s=30) as user,
        RemotePolicy(running.url, timeout_s=30) as admin,
    ):
        old_id = user.infer_stacked(_obs()).checkpoint_id
        ids: list[str] = []
        stop = threading.Event()

        def keep_inferring() -> None:
            while not stop.is_set():
                ids.append(user.infer_stacked(_obs()).checkpoint_id)

        thread = threading.Thread(target=keep_inferring)
        thread.start()
        new_id = admin.load(str(second))
        after = user.infer_stacked(_obs()).checkpoint_id
        stop.set()
        thread.join(timeout=60)
        assert new_id != old_id and after == new_id
        assert set(ids) <= {old_id, new_id}  # every request was answered, by one model or the other
        assert admin.spec.checkpoint_id == new_id


def test_api_key_is_checked(quick_checkpoints: tuple[Path, Path]) -> None:
    config = WorkerConfig(quick_checkpoints[0], port=0, api_key="s3cret")
    with WorkerThread(PolicyWorker(config)) as running:
        with pytest.raises(PolicyConnectionError, match="401"):
            RemotePolicy(running.url, api_key="wrong").connect()
        with pytest.raises(PolicyConnectionError, match="401"):
            RemotePolicy(running.url).connect()
        with RemotePolicy(running.url, api_key="s3cret", timeout_s=10) as policy:
            assert policy.infer_stacked(_obs()).actions.shape == (16, 7)


def test_client_raises_typed_errors() -> None:
    with pytest.raises(PolicyConnectionError):
        RemotePolicy("ws://127.0.0.1:9", connect_timeout_s=2).connect()  # nothing listens there

    metadata = p.ServerMetadata("silent", "x", 7, 16, 8, 2, {"a": (1,)})

    def silent(conn) -> None:  # type: ignore[no-untyped-def]
        conn.send(p.encode(metadata))
        for _ in conn:
            pass  # never answers

    with sync_serve(silent, "127.0.0.1", 0) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        url = f"ws://127.0.0.1:{server.socket.getsockname()[1]}"
        policy = RemotePolicy(url, timeout_s=0.3)
        assert policy.spec.name == "silent"
        with pytest.raises(PolicyTimeout):
            policy.confidence({"a": np.zeros(1)})
        policy.close()
        server.shutdown()
