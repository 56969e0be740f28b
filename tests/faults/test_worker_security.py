"""Issue 13, items 2 and 10 (worker side): nobody controls the policy worker without its key.

Before the fix the worker accepted anyone: it started without an API key (``blendagger up``
never set one), admitted any web page (no Origin check), loaded any path (``../../etc``,
symlinks out, relative to its working directory) and let one client flood inference. Now: a key
is required unless ``allow_unauthenticated`` (loopback only); ``Bearer`` and ``Api-Key`` carry
it; browser Origins get 403; ``load`` is confined to the checkpoint roots (``forbidden``); at
most ``max_connections`` connections with ``max_in_flight_per_connection`` requests each, so a
flooding client's replies cannot crowd out the station's.
"""

from __future__ import annotations

import os
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from policy_worker.client import RemotePolicy
from policy_worker.errors import ConfigError, PolicyConnectionError, RemotePolicyError
from policy_worker.local_policy import LocalDiffusionPolicy
from policy_worker.worker import PolicyWorker, WorkerConfig, WorkerThread
from server.core import protocol as p
from server.core.worker_auth import WORKER_API_KEY_ENV
from server.lab.db import LabError
from server.lab.worker_loader import WorkerCheckpointLoader
from tests.faults.worker_fixtures import Flood, copy_with_id, tiny_checkpoint

KEY = "k3y-for-tests-0123456789"


def _obs() -> dict[str, Any]:
    return {"robot0_eef_pos": np.zeros((2, 3)), "object-state": np.full((2, 3), 0.1)}


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``<root>/served``: the checkpoint the worker serves; ``<root>`` is its checkpoint root."""
    import torch

    torch.set_num_threads(1)
    trained = tiny_checkpoint(tmp_path_factory.mktemp("train"))
    root = tmp_path_factory.mktemp("root")
    return copy_with_id(trained, root / "served", "served-id")


@pytest.fixture(scope="module")
def policy(served: Path) -> LocalDiffusionPolicy:
    return LocalDiffusionPolicy.from_checkpoint(served)


@pytest.fixture(autouse=True)
def no_key_in_env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(WORKER_API_KEY_ENV, raising=False)


@pytest.fixture
def keyed(served: Path, policy: LocalDiffusionPolicy) -> Iterator[WorkerThread]:
    with WorkerThread(PolicyWorker(WorkerConfig(served, port=0, api_key=KEY), policy)) as running:
        yield running


def _handshake(url: str, headers: dict[str, str]) -> int:
    """The HTTP status of a websocket handshake with ``headers`` (101 when admitted)."""
    try:
        with connect(url, additional_headers=headers, open_timeout=10) as ws:
            p.decode_as(p.ServerMetadata, ws.recv(timeout=10))  # type: ignore[arg-type]
            return 101
    except InvalidStatus as exc:
        return exc.response.status_code


# ------------------------------------------------------------------------------------ the key


def test_the_worker_refuses_to_run_without_a_key(served: Path, policy: LocalDiffusionPolicy) -> None:
    with pytest.raises(ConfigError, match="requires an API key"):
        PolicyWorker(WorkerConfig(served, port=0), policy)


def test_without_a_key_it_serves_loopback_only(served: Path, policy: LocalDiffusionPolicy) -> None:
    with pytest.raises(ConfigError, match="loopback only"):
        PolicyWorker(WorkerConfig(served, host="0.0.0.0", allow_unauthenticated=True), policy)
    PolicyWorker(WorkerConfig(served, host="0.0.0.0", api_key=KEY), policy)  # a key: any host
    PolicyWorker(WorkerConfig(served, host="::1", allow_unauthenticated=True), policy)


def test_the_key_comes_from_a_file_or_the_environment(
    served: Path, policy: LocalDiffusionPolicy, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    key_file = tmp_path / "key"
    key_file.write_text(KEY + "\n", encoding="utf-8")
    with WorkerThread(PolicyWorker(WorkerConfig(served, port=0, api_key_file=key_file), policy)) as running:
        assert _handshake(running.url, {"Authorization": f"Bearer {KEY}"}) == 101
        assert _handshake(running.url, {}) == 401
    monkeypatch.setenv(WORKER_API_KEY_ENV, "from-env")
    with WorkerThread(PolicyWorker(WorkerConfig(served, port=0), policy)) as running:
        assert _handshake(running.url, {"Authorization": "Api-Key from-env"}) == 101
        assert _handshake(running.url, {"Authorization": f"Api-Key {KEY}"}) == 401
    key_file.write_text("", encoding="utf-8")
    with pytest.raises(ConfigError, match="empty"):
        PolicyWorker(WorkerConfig(served, port=0, api_key_file=key_file), policy)


def test_either_authorization_scheme_carries_the_key(keyed: WorkerThread) -> None:
    admitted = [
        {"Authorization": f"Bearer {KEY}"},
        {"Authorization": f"Api-Key {KEY}"},  # openpi-client's convention
        {"Authorization": f"api-key {KEY}"},
        {"X-API-Key": KEY},
    ]
    refused = [
        {},
        {"Authorization": "Bearer wrong"},
        {"Authorization": f"Basic {KEY}"},
        {"Authorization": "Api-Key"},
        {"Authorization": f"Bearer {KEY}", "X-API-Key": "another"},  # two keys: no guessing
    ]
    assert [_handshake(keyed.url, h) for h in admitted] == [101] * len(admitted)
    assert [_handshake(keyed.url, h) for h in refused] == [401] * len(refused)
    with RemotePolicy(keyed.url, api_key=KEY, timeout_s=30) as client:
        assert client.infer_stacked(_obs()).actions.shape == (16, 7)


# ------------------------------------------------------------------------------- web pages


def test_browser_origins_are_refused(served: Path, policy: LocalDiffusionPolicy, keyed: WorkerThread) -> None:
    page = {"Origin": "http://evil.example"}
    assert _handshake(keyed.url, {**page, "Authorization": f"Bearer {KEY}"}) == 403
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(
            urllib.request.Request(f"http://127.0.0.1:{keyed.worker.port}/healthz", headers=page)
        )
    assert info.value.code == 403
    config = WorkerConfig(served, port=0, allow_unauthenticated=True)
    with WorkerThread(PolicyWorker(config, policy)) as open_worker:  # no key: the page's best chance
        assert _handshake(open_worker.url, page) == 403
        assert _handshake(open_worker.url, {"Origin": "null"}) == 403
        assert _handshake(open_worker.url, {}) == 101  # a program on this machine
    config = WorkerConfig(served, port=0, api_key=KEY, allowed_origins=("https://lab.example",))
    with WorkerThread(PolicyWorker(config, policy)) as listed:
        assert _handshake(listed.url, {"Origin": "https://lab.example", "X-API-Key": KEY}) == 101
        assert _handshake(listed.url, {"Origin": "https://lab.example.evil", "X-API-Key": KEY}) == 403


# ---------------------------------------------------------------------- checkpoint roots


def test_load_reads_only_under_the_checkpoint_roots(
    served: Path, keyed: WorkerThread, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = served.parent
    outside = copy_with_id(served, tmp_path / "outside", "outside-id")
    (root / "escape").unlink(missing_ok=True)
    (root / "escape").symlink_to(outside, target_is_directory=True)
    if not (root / "inside").exists():
        copy_with_id(served, root / "inside", "inside-id")
    copy_with_id(served, tmp_path / "cwd" / "inside", "cwd-id")
    monkeypatch.chdir(tmp_path / "cwd")  # a relative path must not mean the working directory
    with RemotePolicy(keyed.url, api_key=KEY, timeout_s=60) as client:
        for path in (
            "../../../../etc/passwd",
            "/etc",
            str(outside),
            "escape",
            "inside/../../outside",
            "a\0b",
        ):
            with pytest.raises(RemotePolicyError) as info:
                client.load(path)
            assert info.value.code == "forbidden", (path, info.value)
        assert client.infer_stacked(_obs()).checkpoint_id == "served-id"  # nothing was swapped in
        assert client.load("inside") == "inside-id"  # resolved under the first root
        assert client.load(str(served)) == "served-id"


# ----------------------------------------------------------------------------- flooding

N_FLOOD_CONNECTIONS = 48  # from another process, each keeping 4 requests outstanding
N_STATION_REPLIES = 10


def test_a_flooding_client_does_not_crowd_out_the_station(keyed: WorkerThread) -> None:
    max_connections = keyed.worker.config.max_connections
    flood = Flood(keyed.url, KEY, N_FLOOD_CONNECTIONS)
    with RemotePolicy(keyed.url, api_key=KEY, timeout_s=120) as station, flood:
        while flood.replies.value < 20:  # the flood is running
            time.sleep(0.05)
        before = flood.replies.value
        for _ in range(N_STATION_REPLIES):
            assert station.infer_stacked(_obs()).actions.shape == (16, 7)
        flood_replies = flood.replies.value - before
        admitted, refused, other = flood.admitted.value, flood.refused.value, flood.other_status.value
    # Each station request waits behind at most one request of each other connection, plus the
    # few the flood gets through while the station's reply travels: a bounded share per reply.
    assert (admitted, refused, other) == (max_connections - 1, N_FLOOD_CONNECTIONS - admitted, 0)
    assert flood_replies <= 3 * (max_connections - 1) * N_STATION_REPLIES, flood_replies


def test_one_connection_gets_its_in_flight_requests_then_backpressure(
    served: Path, policy: LocalDiffusionPolicy
) -> None:
    config = WorkerConfig(served, port=0, api_key=KEY, max_in_flight_per_connection=2)
    with WorkerThread(PolicyWorker(config, policy)) as running:
        with connect(running.url, additional_headers={"X-API-Key": KEY}, open_timeout=10) as ws:
            ws.recv(timeout=10)
            for rid in range(1, 7):  # pipelined: answered, none lost, in any order
                ws.send(p.encode(p.InferRequest(rid, _obs())))
            ids = {p.decode_as(p.InferReply, ws.recv(timeout=60)).request_id for _ in range(6)}  # type: ignore[arg-type]
        assert ids == set(range(1, 7))


# ------------------------------------------------------------------------- the lab's loader


def test_the_lab_hot_loader_presents_the_key(
    served: Path, keyed: WorkerThread, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert WorkerCheckpointLoader(keyed.url, api_key=KEY).load(str(served)) == "served-id"
    with pytest.raises(LabError, match="401"):
        WorkerCheckpointLoader(keyed.url).load(str(served))
    monkeypatch.setenv(WORKER_API_KEY_ENV, KEY)  # what blendagger up sets for the server
    assert WorkerCheckpointLoader(keyed.url).load(str(served)) == "served-id"
    with pytest.raises(LabError, match="forbidden"):
        WorkerCheckpointLoader(keyed.url).load(os.devnull)
    with pytest.raises(PolicyConnectionError, match="401"):
        RemotePolicy(keyed.url, api_key="wrong").connect()
