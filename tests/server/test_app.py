"""The HTTP service: health, metrics, staff auth, the operator websocket (lease, deadman, fuzz)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import msgpack
import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from robot_adapters.fake import FakeAdapter
from server.core.episode_reader import read_episode
from server.core.protocol import (
    PROTOCOL_VERSION,
    Ack,
    ErrorCode,
    ErrorMessage,
    OperatorAction,
    OperatorCommand,
    OperatorInput,
    StateSnapshot,
    decode,
    encode,
)
from server.lab.app import create_app
from server.station.loop_types import TickObserver
from server.station.settings import ServerSettings, StationConfig
from server.station.station import Station
from tests.server.fakes import ScriptedPolicy

STAFF = "staff-token-for-tests-0123456789"


class Env:
    def __init__(self, client: TestClient, adapter: FakeAdapter, station: Station) -> None:
        self.client = client
        self.adapter = adapter
        self.station = station

    def operator_token(self, station: str = "station-1") -> str:
        auth = self.client.app.state.auth  # type: ignore[attr-defined]
        return str(auth.create_operator_session(station, ttl_s=600, label="alice").token)


@pytest.fixture
def env(tmp_path: Path) -> Iterator[Env]:
    adapter = FakeAdapter()
    holder: list[Station] = []

    def factory(observer: TickObserver) -> Station:
        config = StationConfig(recorder_dir=tmp_path / "episodes")
        station = Station(config, adapter, ScriptedPolicy(), observer=observer)
        holder.append(station)
        return station

    settings = ServerSettings(var_dir=tmp_path, staff_token=STAFF)
    with TestClient(create_app(settings, factory)) as client:
        yield Env(client, adapter, holder[0])


def recv_until(ws, cls, timeout_s: float = 3.0, pred=lambda m: True):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        message = decode(ws.receive_bytes())
        if isinstance(message, cls) and pred(message):
            return message
    raise AssertionError(f"no {cls.__name__} within {timeout_s} s")


def test_health_metrics_and_static(env: Env) -> None:
    health = env.client.get("/healthz")
    assert health.status_code == 200 and health.json()["status"] == "ok"
    time.sleep(0.2)
    text = env.client.get("/metrics").text
    assert "blendagger_loop_period_seconds_bucket" in text
    # the loop thread's own CPU time and its off-CPU time are measured, not left at zero
    names = ("blendagger_loop_work_cpu_seconds_sum", "blendagger_loop_work_off_cpu_seconds_sum")
    sums = {line.split()[0]: float(line.split()[1]) for line in text.splitlines() if line.startswith(names)}
    assert sums["blendagger_loop_work_cpu_seconds_sum"] > 0.0
    assert sums["blendagger_loop_work_off_cpu_seconds_sum"] >= 0.0
    assert "blendagger_connected_clients" in text
    assert env.client.get("/").status_code == 200
    assert env.client.get("/api/scene-view").status_code == 404  # started without the 3D view


def test_staff_endpoints_refuse_no_token_and_operator_token(env: Env) -> None:
    assert env.client.post("/api/station/emergency-stop").status_code == 401
    operator = {"Authorization": f"Bearer {env.operator_token()}"}
    assert env.client.post("/api/station/emergency-stop", headers=operator).status_code == 403
    assert env.client.post("/api/station/mode", json={"mode": "teleop"}, headers=operator).status_code == 403
    staff = {"Authorization": f"Bearer {STAFF}"}
    bad = env.client.post("/api/station/mode", json={"mode": "nope"}, headers=staff)
    assert bad.status_code == 400 and "valid" in bad.json()["detail"]
    assert env.client.post("/api/station/mode", json={"mode": "hg_dagger"}, headers=staff).status_code == 200
    assert env.client.get("/api/station", headers=staff).json()["mode"] == "hg_dagger"
    started = env.client.post("/api/station/episode/start", json={"seed": 1}, headers=staff)
    assert started.status_code == 200
    assert env.client.post("/api/station/episode/start", json={}, headers=staff).status_code == 409
    time.sleep(0.3)
    stopped = env.client.post("/api/station/episode/stop", json={}, headers=staff).json()
    assert stopped["n_ticks"] > 3 and not stopped["interrupted"]
    assert env.client.post("/api/station/emergency-stop", headers=staff).json() == {"estopped": True}
    assert env.adapter.estopped


@pytest.mark.parametrize("token", ["", "not-a-token"])
def test_websocket_without_valid_token_is_closed_1008(env: Env, token: str) -> None:
    with env.client.websocket_connect(f"/ws/operator?token={token}") as ws:
        error = decode(ws.receive_bytes())
        assert isinstance(error, ErrorMessage) and error.code is ErrorCode.UNAUTHORIZED
        with pytest.raises(WebSocketDisconnect) as info:
            ws.receive_bytes()
    assert info.value.code == 1008


def test_operator_token_for_another_station_is_refused(env: Env) -> None:
    with env.client.websocket_connect(f"/ws/operator?token={env.operator_token('station-9')}") as ws:
        error = decode(ws.receive_bytes())
        assert isinstance(error, ErrorMessage) and "station-9" in error.message


def test_lease_intervention_and_deadman(env: Env) -> None:
    token = env.operator_token()
    with (
        env.client.websocket_connect(f"/ws/operator?token={token}") as watcher_ws,
        env.client.websocket_connect(f"/ws/operator?token={token}") as ws,
    ):
        snapshot = recv_until(ws, StateSnapshot)
        assert not snapshot.you_control
        ws.send_bytes(encode(OperatorCommand(OperatorAction.CLAIM)))
        recv_until(ws, Ack)
        watcher_ws.send_bytes(encode(OperatorCommand(OperatorAction.CLAIM)))
        refused = recv_until(watcher_ws, ErrorMessage)
        assert refused.code is ErrorCode.FORBIDDEN and "alice" in refused.message
        ws.send_bytes(encode(OperatorCommand(OperatorAction.START_EPISODE)))
        recv_until(ws, Ack, pred=lambda m: "started" in m.detail)
        for seq in range(15):  # ~0.5 s at 30 Hz, pushing against the policy's +x
            ws.send_bytes(encode(OperatorInput(seq=seq, twist=(-0.9, 0.0, 0.0, 0.0, 0.0, 0.0))))
            time.sleep(1 / 30)
        mine = recv_until(
            ws, StateSnapshot, pred=lambda s: s.you_control and s.intervening[0] and s.alpha[0] < 0.2
        )
        assert mine.controller == "alice" and mine.human_command[0] == pytest.approx(-0.9)
        # Stop sending while intervening: the deadman hands control back within ~200 ms.
        tripped = recv_until(ws, StateSnapshot, pred=lambda s: s.deadman_tripped)
        assert "deadman" in tripped.hold_reason and not any(tripped.intervening)
        recv_until(ws, StateSnapshot, pred=lambda s: s.alpha[0] > 0.95)
        ws.send_bytes(encode(OperatorCommand(OperatorAction.STOP_EPISODE)))
        recv_until(ws, Ack, pred=lambda m: "stopped" in m.detail)
    env.station.sync_recorder()
    (path,) = sorted((env.station.config.recorder_dir).glob("op-*.episode"))
    cols = read_episode(path).columns
    present = cols["human_present"]
    assert present.any() and not present[-5:].any()
    assert cols["alpha"][:, 0].min() < 0.2
    header = read_episode(path).header
    assert header.metadata["operator"] == "alice" and "operator_session_id" in header.metadata
    assert header.metadata["participant"] == "alice"


def test_disconnect_while_intervening_ends_intervention(env: Env) -> None:
    staff = {"Authorization": f"Bearer {STAFF}"}
    env.client.post("/api/station/episode/start", json={"episode_id": "disc"}, headers=staff)
    with env.client.websocket_connect(f"/ws/operator?token={env.operator_token()}") as ws:
        ws.send_bytes(encode(OperatorCommand(OperatorAction.CLAIM)))
        recv_until(ws, Ack)
        for seq in range(10):
            ws.send_bytes(encode(OperatorInput(seq=seq, twist=(0.0, 0.0, -0.9, 0.0, 0.0, 0.0))))
            time.sleep(1 / 30)
    time.sleep(0.2)
    assert env.station.sessions.controller_id() is None
    snapshot = env.station.snapshot()
    assert not any(snapshot.intervening) and snapshot.controller == ""
    env.client.post("/api/station/episode/stop", json={}, headers=staff)


def _raw(payload: object) -> bytes:
    data: bytes = msgpack.packb(payload, use_bin_type=True)
    return data


def test_fuzzed_operator_frames_never_reach_the_robot(env: Env) -> None:
    rng = np.random.default_rng(0)
    staff = {"Authorization": f"Bearer {STAFF}"}
    env.client.post("/api/station/episode/start", json={"episode_id": "fuzz"}, headers=staff)
    good = {"type": "operator_input", "v": PROTOCOL_VERSION, "seq": 1, "twist": [0.1] * 6}
    frames: list[bytes] = [
        b"",
        b"\xc1",
        b"\xff" * 5000,  # oversized
        _raw([1, 2, 3]),
        _raw({"type": "operator_input"}),
        _raw({**good, "v": 99}),
        _raw({**good, "type": "infer"}),
        _raw({**good, "type": "nope"}),
        _raw({**good, "twist": [float("nan")] * 6}),
        _raw({**good, "twist": [float("inf"), 0, 0, 0, 0, 0]}),
        _raw({**good, "twist": [5.0, 0, 0, 0, 0, 0]}),
        _raw({**good, "twist": [0.1] * 5}),
        _raw({**good, "twist": "abc"}),
        _raw({**good, "seq": -1}),
        _raw({**good, "gripper": 1e300}),
        _raw({**good, "twist": [{"__ndarray__": True}] * 6}),
        _raw({"type": "operator_command", "v": PROTOCOL_VERSION, "action": "self_destruct"}),
    ]
    frames += [rng.bytes(int(rng.integers(1, 200))) for _ in range(200)]
    with env.client.websocket_connect(f"/ws/operator?token={env.operator_token()}") as ws:
        ws.send_bytes(encode(OperatorCommand(OperatorAction.CLAIM)))
        recv_until(ws, Ack)
        for frame in frames:
            ws.send_bytes(frame)
            time.sleep(0.001)
        ws.send_text("hello")
        errors = []
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            message = decode(ws.receive_bytes())
            if isinstance(message, ErrorMessage):
                errors.append(message.code)
        assert {ErrorCode.FRAME_TOO_LARGE, ErrorCode.INVALID_FIELD, ErrorCode.MALFORMED_FRAME} <= set(errors)
        # Flood: far above 120 Hz.
        for seq in range(200):
            ws.send_bytes(encode(OperatorInput(seq=seq + 10, twist=(0.0,) * 6)))
        recv_until(ws, ErrorMessage, pred=lambda m: m.code is ErrorCode.RATE_LIMITED)
    assert env.client.get("/healthz").status_code == 200
    env.client.post("/api/station/episode/stop", json={}, headers=staff)
    requested = np.asarray(env.adapter.requested)
    assert np.isfinite(requested).all() and np.abs(requested).max() <= 1.0
    sent = np.asarray([s.action for s in env.adapter.sent])
    assert np.isfinite(sent).all() and np.abs(sent).max() <= 1.0
