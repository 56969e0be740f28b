"""``OpenPiPolicy`` driving a FakeAdapter station from openpi policy servers.

Two servers: this worker (openpi's protocol on its port, an API key required) and a stand-in
for openpi's ``serve_policy`` (``openpi.serving.websocket_policy_server``, whose package needs
JAX and model weights): the same handler, line for line in what it sends (metadata map, reply
maps with ``actions`` and ``server_timing``, a traceback text frame and close 1011 on error),
around a scripted reaching policy that reports no confidence.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from websockets.sync.server import Server, ServerConnection, serve

from policy_worker.errors import PolicyConnectionError, PolicyTimeout, RemotePolicyError
from policy_worker.observation_confidence import ObservationConfidence, beside
from policy_worker.openpi_compat import OpenPiLink
from policy_worker.openpi_policy import FIXED_CONFIDENCE_WARNING, OpenPiPolicy
from robot_adapters.fake import FakeAdapter, FakeConfig
from server.cli.station_build import build_policy
from server.cli.station_file import setup_from_table
from server.cli.station_setup import StationSetupError
from server.core import msgpack_arrays
from server.core.episode_reader import read_episode
from tests.interop import openpi_support
from tests.interop.openpi_support import KEY, Trained, run_station

fake_trained = openpi_support.fake_trained  # session fixtures, shared with test_openpi_client.py
keyed_worker = openpi_support.keyed_worker

SHAPES = FakeAdapter(FakeConfig()).spec.observation_shapes


class OpenPiStyleServer:
    """openpi's ``WebsocketPolicyServer._handler`` around ``policy(obs) -> dict``."""

    def __init__(self, policy: Any, metadata: dict[str, Any] | None = None) -> None:
        self.policy = policy
        self.metadata = metadata or {}
        self.requests: list[dict[str, Any]] = []
        self.connections = 0
        self._server: Server = serve(self._handler, "127.0.0.1", 0, compression=None, max_size=None)
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self._server.socket.getsockname()[1]}"

    def __enter__(self) -> OpenPiStyleServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.shutdown()
        self._thread.join(timeout=10)

    def _handler(self, websocket: ServerConnection) -> None:
        self.connections += 1
        websocket.send(msgpack_arrays.packb(self.metadata))
        while True:
            try:
                obs = msgpack_arrays.unpackb(websocket.recv())  # type: ignore[arg-type]
                assert isinstance(obs, dict)
                self.requests.append(obs)
                t0 = time.monotonic()
                action = self.policy(obs)
                action["server_timing"] = {"infer_ms": (time.monotonic() - t0) * 1000}
                websocket.send(msgpack_arrays.packb(action))
            except Exception as exc:
                if type(exc).__name__.startswith("ConnectionClosed"):
                    break
                websocket.send(traceback.format_exc())
                websocket.close(1011, "Internal server error. Traceback included in previous frame.")
                break


def reach(obs: dict[str, Any]) -> dict[str, Any]:
    """Ten actions from the observation: towards the goal (object-state[:3]), gripper open."""
    error = np.asarray(obs["object-state"][:3]) - np.asarray(obs["robot0_eef_pos"])
    action = np.zeros(7)
    action[:3] = np.clip(10.0 * error, -1.0, 1.0)
    action[6] = -1.0
    return {"actions": np.repeat(action[None], 10, axis=0), "state": obs["robot0_eef_pos"]}


@pytest.fixture(scope="module")
def knn(fake_trained: Trained) -> ObservationConfidence:
    fitted = ObservationConfidence.from_dirs([fake_trained.demos])
    return ObservationConfidence.load(fitted.save(beside(fake_trained.checkpoint)))


def test_station_on_the_worker_with_observation_knn_confidence(
    keyed_worker: str, knn: ObservationConfidence, tmp_path: Path
) -> None:
    policy = OpenPiPolicy(keyed_worker, 7, api_key=KEY, confidence=knn, timeout_s=30.0)
    spec = policy.spec  # this worker: its own horizon, T_a and T_o
    assert (spec.horizon, spec.n_action_steps, spec.obs_history) == (16, 8, 2)
    path, warning = run_station(policy, tmp_path, seed=11, ticks=20)
    assert warning == ""
    episode = read_episode(path)
    cols = episode.columns
    assert episode.n_ticks == 20 and cols["policy_available"].all()
    # each chunk's C is the observation kNN's on the newest observation of its request
    for tick in (0, 8, 16):  # synchronous broker: a request every T_a = 8 ticks
        obs = {k: episode.observation[k][tick] for k in knn.keys}
        expected = knn.confidence(obs)
        assert cols["confidence"][tick : tick + 8] == pytest.approx(expected, abs=1e-6)
        assert cols["knn_distance"][tick] == pytest.approx(knn.distance(obs), rel=1e-5)
    far = {k: np.asarray(v) + 3.0 for k, v in obs.items()}
    assert policy.confidence(far) == 0.0
    assert policy.confidence(obs) == pytest.approx(knn.confidence(obs))


def test_without_knn_the_worker_reports_its_own_confidence(keyed_worker: str, tmp_path: Path) -> None:
    policy = OpenPiPolicy(keyed_worker, 7, api_key=KEY, timeout_s=30.0)
    path, warning = run_station(policy, tmp_path, seed=12, ticks=9)
    cols = read_episode(path).columns
    assert warning == "" and cols["policy_available"].all()
    assert cols["confidence"].min() >= 0.0 and cols["confidence"].max() <= 1.0


def test_openpi_server_without_confidence_gives_c_1_and_a_warning(tmp_path: Path) -> None:
    with OpenPiStyleServer(reach) as server:
        policy = OpenPiPolicy(server.url, 7, OpenPiLink(n_action_steps=5), observation_shapes=SHAPES)
        assert policy.spec.n_action_steps == 5 and policy.spec.obs_history == 1
        path, warning = run_station(policy, tmp_path, seed=13, ticks=30)
    assert warning.startswith(FIXED_CONFIDENCE_WARNING)
    episode = read_episode(path)
    cols = episode.columns
    assert cols["policy_available"].all() and np.all(cols["confidence"] == 1.0)
    assert len(server.requests) == 6  # one request every 5 ticks
    first = server.requests[0]
    assert set(first) == set(SHAPES) and first["robot0_eef_pos"].shape == (3,)  # one observation
    np.testing.assert_allclose(first["robot0_eef_pos"], episode.observation["robot0_eef_pos"][0])
    start = float(
        np.linalg.norm(episode.observation["robot0_eef_pos"][0] - episode.observation["object-state"][0, :3])
    )
    end = float(
        np.linalg.norm(
            episode.observation["robot0_eef_pos"][-1] - episode.observation["object-state"][-1, :3]
        )
    )
    assert end < start  # the chunks were executed: the arm moved towards the goal


def test_key_mapping_state_vector_and_prompt() -> None:
    link = OpenPiLink(
        rename={"robot0_eef_quat": "observation/quat"},
        state_key="observation/state",
        state_keys=("robot0_eef_pos", "robot0_gripper_qpos"),
        prompt="reach the goal",
        send_unmapped=False,
    )
    with OpenPiStyleServer(lambda obs: {"actions": np.zeros((4, 7))}) as server:
        with OpenPiPolicy(server.url, 7, link) as policy:
            obs = FakeAdapter(FakeConfig())
            obs.connect()
            first = obs.reset(seed=1)
            chunk = policy.infer([first])
            assert chunk.actions.shape == (4, 7) and chunk.confidence == 1.0
            assert "server_infer_ms" in chunk.timings_ms
        sent = server.requests[0]
    assert set(sent) == {"observation/quat", "observation/state", "prompt"}
    assert sent["prompt"] == "reach the goal" and sent["observation/state"].dtype == np.float32
    np.testing.assert_allclose(
        sent["observation/state"], np.concatenate([first["robot0_eef_pos"], first["robot0_gripper_qpos"]])
    )


def test_errors_timeouts_and_reconnection(keyed_worker: str) -> None:
    obs = FakeAdapter(FakeConfig())
    obs.connect()
    good = obs.reset(seed=2)
    policy = OpenPiPolicy(keyed_worker, 7, api_key=KEY, timeout_s=30.0)
    with pytest.raises(RemotePolicyError, match="object-state") as info:  # the worker's text frame
        policy.infer([{k: v for k, v in good.items() if k != "object-state"}])
    assert info.value.code == "internal"
    assert policy.infer([good]).actions.shape == (16, 7)  # a new connection
    with pytest.raises(PolicyConnectionError, match="HTTP 401"):
        OpenPiPolicy(keyed_worker, 7, api_key="wrong").connect()
    with pytest.raises(RemotePolicyError, match="action_dim 7, the station 6"):
        OpenPiPolicy(keyed_worker, 6, api_key=KEY, timeout_s=30.0).infer([good])

    calls = {"n": 0}

    def slow_once(o: dict[str, Any]) -> dict[str, Any]:
        calls["n"] += 1
        if calls["n"] == 1:
            time.sleep(1.5)
        return {"actions": np.full((3, 7), 2.0 if calls["n"] == 2 else 0.5)}

    with OpenPiStyleServer(slow_once) as server:
        policy = OpenPiPolicy(server.url, 7, timeout_s=0.5)
        with pytest.raises(PolicyTimeout):
            policy.infer([good])
        chunk = policy.infer([good])  # the late reply was not taken for this one
        assert np.all(chunk.actions == 1.0) and "clipped" in policy.warning()
        assert server.connections == 2
        assert np.all(policy.infer([good]).actions == 0.5) and "clipped" not in policy.warning()
    with (
        OpenPiStyleServer(lambda o: {"no": "actions"}) as server,
        pytest.raises(RemotePolicyError, match="no numeric 'actions'"),
    ):
        OpenPiPolicy(server.url, 7).infer([good])


@pytest.fixture
def station_table(
    keyed_worker: str, knn: ObservationConfidence, fake_trained: Trained
) -> Iterator[dict[str, Any]]:
    yield {
        "adapter": "fake",
        "worker": {
            "url": keyed_worker,
            "protocol": "openpi",
            "confidence_knn": str(beside(fake_trained.checkpoint)),
            "openpi": {"n_action_steps": 4, "rename": {"object-state": "observation/object"}},
        },
    }


def test_a_station_file_selects_openpi(station_table: dict[str, Any], tmp_path: Path) -> None:
    setup = setup_from_table(station_table)
    assert setup.worker.protocol == "openpi" and setup.worker.openpi.rename == {
        "object-state": "observation/object"
    }
    adapter = FakeAdapter(FakeConfig())
    policy = build_policy(setup, adapter, KEY)
    assert isinstance(policy, OpenPiPolicy) and policy.observation_confidence is not None
    assert policy.link.n_action_steps == 4
    policy.close()
    bad = {**station_table, "worker": {**station_table["worker"], "protocol": "blendagger"}}
    with pytest.raises(StationSetupError, match=r"worker\.confidence_knn: is for protocol 'openpi'"):
        setup_from_table(bad)
    missing = {**station_table, "worker": {**station_table["worker"], "confidence_knn": str(tmp_path)}}
    with pytest.raises(StationSetupError, match=r"worker\.confidence_knn: bad observation kNN"):
        build_policy(setup_from_table(missing), adapter, KEY)
    with pytest.raises(StationSetupError, match=r"worker\.openpi\.state_key: must come with state_keys"):
        setup_from_table({**station_table, "worker": {"url": setup.worker.url, "openpi": {"state_key": "s"}}})
