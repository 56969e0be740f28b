"""openpi's own client, unchanged, against a worker that requires an API key.

``openpi_client.websocket_client_policy.WebsocketClientPolicy`` (PyPI openpi-client 0.1.2) sends
its key as ``Authorization: Api-Key``, reads the metadata frame, sends bare observation maps and
raises when the server answers with a text frame (openpi's error convention).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

openpi_client = pytest.importorskip("openpi_client.websocket_client_policy")

from websockets.exceptions import ConnectionClosed, InvalidStatus  # noqa: E402

from policy_worker.client import RemotePolicy  # noqa: E402
from policy_worker.errors import RemotePolicyError  # noqa: E402
from robot_adapters.fake import FakeAdapter, FakeConfig  # noqa: E402
from tests.interop import openpi_support  # noqa: E402
from tests.interop.openpi_support import KEY  # noqa: E402

WebsocketClientPolicy = openpi_client.WebsocketClientPolicy
fake_trained = openpi_support.fake_trained  # session fixtures, shared with test_openpi_policy.py
keyed_worker = openpi_support.keyed_worker


def _observation() -> dict[str, npt.NDArray[Any]]:
    adapter = FakeAdapter(FakeConfig())
    adapter.connect()
    return adapter.reset(seed=7)


def test_metadata_and_actions(keyed_worker: str) -> None:
    client = WebsocketClientPolicy(keyed_worker, api_key=KEY)
    metadata = client.get_server_metadata()
    assert metadata["action_dim"] == 7 and metadata["horizon"] == 16 and metadata["obs_history"] == 2
    assert set(metadata["observation_shapes"]) == set(FakeAdapter(FakeConfig()).spec.observation_shapes)
    obs = _observation()
    reply = client.infer(obs)
    assert reply["actions"].shape == (16, 7) and reply["actions"].dtype == np.float64
    assert np.all(np.abs(reply["actions"]) <= 1.0)
    assert 0.0 <= reply["confidence"] <= 1.0 and reply["server_timing"]["infer_ms"] > 0
    # openpi's key conventions: "observation/<key>" flat keys, nested maps, a prompt string
    prefixed = {f"observation/{k}": v for k, v in obs.items()} | {"prompt": "reach the goal"}
    assert client.infer(prefixed)["actions"].shape == (16, 7)
    assert client.infer({"observation": dict(obs)})["actions"].shape == (16, 7)
    # one state vector split into the policy's 1-D keys, in the metadata's order
    state = np.concatenate([obs[k] for k in metadata["observation_shapes"]])
    assert client.infer({"observation/state": state})["actions"].shape == (16, 7)
    # a history (T_o, *shape) oldest first
    stacked = {k: np.stack([v, v]) for k, v in obs.items()}
    assert client.infer(stacked)["actions"].shape == (16, 7)


def test_a_wrong_or_missing_key_is_refused_with_401(keyed_worker: str) -> None:
    for key in ("wrong-key", None):
        with pytest.raises(InvalidStatus) as info:
            WebsocketClientPolicy(keyed_worker, api_key=key)
        assert info.value.response.status_code == 401
        assert b"API key" in info.value.response.body


def test_a_malformed_observation_makes_the_client_raise(keyed_worker: str) -> None:
    obs = _observation()
    for bad, why in [
        ({k: v for k, v in obs.items() if k != "object-state"}, "object-state"),
        ({**obs, "robot0_eef_pos": np.zeros(4)}, "robot0_eef_pos"),
        ({**obs, "robot0_eef_pos": "not an array"}, "numeric array"),
        ({"observation/state": np.zeros(5)}, "state vector must have 22 values"),
    ]:
        client = WebsocketClientPolicy(keyed_worker, api_key=KEY)
        with pytest.raises(RuntimeError, match="Error in inference server") as info:
            client.infer(bad)
        assert why in str(info.value)
        with pytest.raises(ConnectionClosed) as closed:  # openpi's server closes after an error
            client.infer(obs)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1011
    assert WebsocketClientPolicy(keyed_worker, api_key=KEY).infer(obs)["actions"].shape == (16, 7)


def test_the_worker_protocol_still_works_beside_openpi_clients(keyed_worker: str) -> None:
    obs = _observation()
    openpi = WebsocketClientPolicy(keyed_worker, api_key=KEY)
    with RemotePolicy(keyed_worker, api_key=KEY, timeout_s=30) as own:
        assert openpi.infer(obs)["actions"].shape == (16, 7)
        chunk = own.infer([obs, obs])
        assert chunk.actions.shape == (16, 7) and 0.0 <= chunk.confidence <= 1.0
        with pytest.raises(RemotePolicyError) as info:  # typed errors; the connection stays open
            own.infer_stacked({"robot0_eef_pos": np.zeros((2, 4))})
        assert info.value.code == "invalid_field"
        assert own.infer([obs]).actions.shape == (16, 7)
        assert openpi.infer(obs)["actions"].shape == (16, 7)
