"""The page's camera views over ``/ws/cameras``: auth, frames, latest-wins flow control, stale and lost.

A real app around a station with the fake adapter and two fake cameras (``FakeFrameSource``
behind ``ThreadedCamera`` in the station's ``CameraHub``), driven through Starlette's test client.
"""

from __future__ import annotations

import io
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image
from starlette.websockets import WebSocketDisconnect

from robot_adapters.cameras import (
    CameraState,
    CameraStatus,
    FakeCameraConfig,
    FakeFrameSource,
    ThreadedCamera,
    read_stamp,
)
from robot_adapters.fake import FakeAdapter
from server.lab.app import create_app
from server.lab.camera_stream import (
    FRAME_HEADER,
    CameraJpegEncoder,
    CameraStreamConfig,
    CameraStreamError,
    EncodedFrame,
    camera_view_status,
    pack_frame,
    unpack_frame,
)
from server.station.camera_hub import CameraHub
from server.station.loop_types import TickObserver
from server.station.settings import ServerSettings, StationConfig
from server.station.station import Station
from tests.server.fakes import ScriptedPolicy

pytestmark = pytest.mark.timeout(120)

STAFF = "staff-token-for-camera-tests-0123456789"
STALE_LIMIT_S = 0.3


class Env:
    def __init__(self, client: TestClient, sources: dict[str, FakeFrameSource]) -> None:
        self.client = client
        self.sources = sources

    @property
    def app(self) -> Any:
        return self.client.app

    def operator_token(self, station: str = "station-1") -> str:
        return str(self.app.state.auth.create_operator_session(station, ttl_s=600, label="op").token)


def _station_factory(tmp_path: Path, sources: dict[str, FakeFrameSource]) -> Any:
    def factory(observer: TickObserver) -> Station:
        hub = CameraHub([ThreadedCamera(s) for s in sources.values()], stale_limit_s=STALE_LIMIT_S)
        config = StationConfig(recorder_dir=tmp_path / "episodes")
        return Station(config, FakeAdapter(), ScriptedPolicy(), observer=observer, cameras=hub)

    return factory


@pytest.fixture
def env(tmp_path: Path) -> Iterator[Env]:
    sources = {
        name: FakeFrameSource(FakeCameraConfig(name=name, width_px=128, height_px=96, fps=30.0))
        for name in ("external", "wrist")
    }
    settings = ServerSettings(var_dir=tmp_path, staff_token=STAFF)
    with TestClient(create_app(settings, _station_factory(tmp_path, sources))) as client:
        yield Env(client, sources)


def _hello(ws: Any) -> dict[str, Any]:
    message = json.loads(ws.receive_text())
    assert message["type"] == "hello", message
    return message  # type: ignore[no-any-return]


def _next(ws: Any) -> tuple[str, Any]:
    """("frame", (header, jpeg)) or ("status", message) or ("error", message)."""
    message = ws.receive()
    if message.get("bytes") is not None:
        return "frame", unpack_frame(message["bytes"])
    if message.get("text") is not None:
        parsed = json.loads(message["text"])
        return parsed["type"], parsed
    raise WebSocketDisconnect(message.get("code", 1000))


def _frames(ws: Any, n: int, ack: bool = True, timeout_s: float = 10.0) -> list[tuple[dict[str, Any], bytes]]:
    frames: list[tuple[dict[str, Any], bytes]] = []
    deadline = time.monotonic() + timeout_s
    while len(frames) < n:
        assert time.monotonic() < deadline, f"only {len(frames)} of {n} frames in {timeout_s} s"
        kind, value = _next(ws)
        if kind == "frame":
            frames.append(value)
            if ack:
                ws.send_text(json.dumps({"ack": value[0]["seq"]}))
    return frames


def _status(ws: Any, camera: str, kind: str, timeout_s: float = 5.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        message_kind, value = _next(ws)
        if message_kind == "frame":
            ws.send_text(json.dumps({"ack": value[0]["seq"]}))
        elif message_kind == "status":
            entry = next(c for c in value["cameras"] if c["name"] == camera)
            if entry["kind"] == kind:
                return entry  # type: ignore[no-any-return]
    raise AssertionError(f"camera {camera} not {kind} within {timeout_s} s")


@pytest.mark.parametrize("token", ["", "not-a-token"])
def test_a_page_without_a_valid_token_is_refused(env: Env, token: str) -> None:
    with env.client.websocket_connect(f"/ws/cameras?token={token}") as ws:
        error = json.loads(ws.receive_text())
        assert error["type"] == "error" and error["code"] == "unauthorized"
        with pytest.raises(WebSocketDisconnect) as info:
            ws.receive_text()
    assert info.value.code == 1008
    other = env.operator_token(station="another-station")
    with env.client.websocket_connect(f"/ws/cameras?token={other}") as ws:
        assert "another-station" in json.loads(ws.receive_text())["message"]


def test_both_cameras_stream_jpeg_frames_that_carry_their_index_and_age(env: Env) -> None:
    with env.client.websocket_connect(f"/ws/cameras?token={env.operator_token()}") as ws:
        hello = _hello(ws)
        assert hello["cameras"] == ["external", "wrist"]
        assert hello["stale_limit_s"] == pytest.approx(STALE_LIMIT_S)
        frames = _frames(ws, 30)
    by_camera: dict[int, list[dict[str, Any]]] = {0: [], 1: []}
    for header, jpeg in frames:
        image = np.asarray(Image.open(io.BytesIO(jpeg)).convert("RGB"))
        assert image.shape == (96, 128, 3) and (header["width"], header["height"]) == (128, 96)
        assert read_stamp(image).number == header["index"]  # the pixels are that frame's
        assert 0 <= header["age_ms"] < 1000
        by_camera[header["slot"]].append(header)
    for slot, headers in by_camera.items():
        indices = [h["index"] for h in headers]
        assert len(indices) >= 5, f"camera {slot} sent {len(indices)} of 30 frames"
        assert indices == sorted(set(indices)), f"camera {slot} frames out of order or repeated: {indices}"
    encoder = env.app.state.camera_stream
    assert encoder.frames_encoded >= len(frames)
    assert encoder._thread.name == "camera-jpeg"  # encoded on its own thread, not the loop's


def test_a_page_that_does_not_acknowledge_gets_no_queue_of_frames(env: Env) -> None:
    config = env.app.state.camera_stream.config
    with env.client.websocket_connect(f"/ws/cameras?token={env.operator_token()}") as ws:
        _hello(ws)
        first = _frames(ws, 2 * config.max_in_flight, ack=False)
        deadline = time.monotonic() + 0.8  # 24 frames per camera were captured meanwhile
        extra = 0
        while time.monotonic() < deadline:
            kind, _ = _next(ws)  # status messages keep coming at 4 Hz
            extra += kind == "frame"
        assert extra == 0, "frames beyond the unacknowledged limit were sent"
        newest = max(h["index"] for h, _ in first if h["slot"] == 0)
        ws.send_text(json.dumps({"ack": next(h["seq"] for h, _ in first if h["slot"] == 0)}))
        header, _ = next(f for f in _frames(ws, 4, ack=False) if f[0]["slot"] == 0)
        # latest wins: the frame after the ack is the newest, not the next one in line
        assert header["index"] > newest + 10, (header["index"], newest)


def test_the_page_rate_caps_the_frames_of_each_camera(env: Env) -> None:
    token = env.operator_token()
    with env.client.websocket_connect(f"/ws/cameras?token={token}&fps=5") as ws:
        assert _hello(ws)["max_fps"] == 5
        started = time.monotonic()
        frames = _frames(ws, 12)
        elapsed_s = time.monotonic() - started
    per_camera = max(sum(h["slot"] == slot for h, _ in frames) for slot in (0, 1))
    assert per_camera <= 5 * elapsed_s + 1.5, (per_camera, elapsed_s)


def test_a_paused_camera_is_stale_with_its_age_and_a_failed_one_lost(env: Env) -> None:
    with env.client.websocket_connect(f"/ws/cameras?token={env.operator_token()}") as ws:
        _hello(ws)
        assert _status(ws, "wrist", "live")["state"] == "streaming"
        env.sources["wrist"].pause()
        stale = _status(ws, "wrist", "stale")
        assert stale["age_s"] > STALE_LIMIT_S
        assert _status(ws, "external", "live")["age_s"] < STALE_LIMIT_S  # the other one is fine
        env.sources["wrist"].resume()
        _status(ws, "wrist", "live")
        env.sources["external"].fail("unplugged in the test")
        lost = _status(ws, "external", "lost")
        assert lost["state"] == "failed" and "unplugged in the test" in lost["reason"]
        env.sources["external"].recover()
        _status(ws, "external", "live", timeout_s=10.0)


def test_a_revoked_session_ends_the_camera_stream(env: Env) -> None:
    auth = env.app.state.auth
    created = auth.create_operator_session("station-1", ttl_s=600, label="op")
    with env.client.websocket_connect(f"/ws/cameras?token={created.token}") as ws:
        _hello(ws)
        _frames(ws, 2)
        auth.revoke(created.session_id)
        with pytest.raises(WebSocketDisconnect) as info:
            while True:
                kind, value = _next(ws)
                if kind == "error":
                    assert value["code"] == "unauthorized" and "revoked" in value["message"]
    assert info.value.code == 4401


def test_a_station_without_cameras_says_so_and_closes(tmp_path: Path) -> None:
    def factory(observer: TickObserver) -> Station:
        config = StationConfig(recorder_dir=tmp_path / "episodes")
        return Station(config, FakeAdapter(), ScriptedPolicy(), observer=observer)

    with TestClient(create_app(ServerSettings(var_dir=tmp_path, staff_token=STAFF), factory)) as client:
        assert client.app.state.camera_stream is None  # type: ignore[attr-defined]
        with client.websocket_connect(f"/ws/cameras?token={STAFF}") as ws:
            assert _hello(ws)["cameras"] == []
            with pytest.raises(WebSocketDisconnect) as info:
                ws.receive_text()
        assert info.value.code == 1000


# ------------------------------------------------------------------------------- no server


class _Feed:
    """A camera feed over real fake cameras, counting which threads read it."""

    def __init__(self, cameras: list[ThreadedCamera]) -> None:
        self.hub = CameraHub(cameras, stale_limit_s=1.0)
        self.threads: set[str] = set()

    names = property(lambda self: self.hub.names)
    stale_limit_s = property(lambda self: self.hub.stale_limit_s)

    def latest(self, name: str) -> Any:
        self.threads.add(threading.current_thread().name)
        return self.hub.latest(name)

    def status(self, name: str) -> CameraStatus:
        return self.hub.status(name)


def test_the_encoder_works_only_while_a_page_watches() -> None:
    import asyncio

    source = FakeFrameSource(FakeCameraConfig(name="front", width_px=64, height_px=48, fps=30.0))
    feed = _Feed([ThreadedCamera(source)])
    encoder = CameraJpegEncoder(feed, CameraStreamConfig(max_fps=20.0))
    loop = asyncio.new_event_loop()
    with feed.hub:
        encoder.start()
        try:
            time.sleep(0.4)
            assert encoder.frames_encoded == 0 and encoder.latest("front") is None  # nobody watches
            watcher = encoder.watch(loop)
            time.sleep(0.6)
            encoded = encoder.frames_encoded
            assert 5 <= encoded <= 20 * 0.6 + 3  # at most max_fps per camera
            assert encoder.latest("front") is not None
            encoder.unwatch(watcher)
            time.sleep(0.6)
            assert encoder.frames_encoded <= encoded + 1
        finally:
            encoder.close()
            loop.close()
    assert feed.threads == {"camera-jpeg"}


def test_frame_messages_round_trip_and_bad_ones_are_refused() -> None:
    frame = EncodedFrame(
        "front", 2**33 + 5, b"\xff\xd8jpeg", 128, 96, captured_monotonic_s=10.0, encode_ms=0.4
    )
    header, jpeg = unpack_frame(pack_frame(3, 77, frame, now_monotonic_s=10.25))
    assert jpeg == b"\xff\xd8jpeg"
    assert header["slot"] == 3 and header["seq"] == 77 and header["index"] == 5  # 32-bit index
    assert header["age_ms"] == pytest.approx(250.0, abs=0.01)
    assert (header["width"], header["height"]) == (128, 96)
    with pytest.raises(CameraStreamError, match="at least"):
        unpack_frame(b"\x01\x00")
    with pytest.raises(CameraStreamError, match="version"):
        unpack_frame(b"\x09" + bytes(FRAME_HEADER.size))


def test_camera_view_status_follows_the_stations_stale_rule() -> None:
    def status(state: CameraState, age_s: float | None, reason: str = "") -> CameraStatus:
        return CameraStatus("cam", state, reason, 10, 0, 0, 0, age_s)

    assert camera_view_status("cam", status(CameraState.STREAMING, 0.05), 0.1)["kind"] == "live"
    assert camera_view_status("cam", status(CameraState.STREAMING, 0.15), 0.1)["kind"] == "stale"
    lost = camera_view_status("cam", status(CameraState.FAILED, 0.05, "unplugged"), 0.1)
    assert (lost["kind"], lost["reason"]) == ("lost", "unplugged")
    assert camera_view_status("cam", status(CameraState.STREAMING, None), 0.1)["reason"] == "no frame yet"
    assert camera_view_status("cam", status(CameraState.ENDED, 3.0), 0.1)["kind"] == "lost"


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("max_fps", 0.0),
        ("max_fps", float("nan")),
        ("jpeg_quality", 100),
        ("max_in_flight", 0),
        ("status_period_s", 0.0),
    ],
)
def test_stream_config_is_validated(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        CameraStreamConfig(**{field: value})  # type: ignore[arg-type]
