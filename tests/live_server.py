"""The real app (fake adapter, scripted policy) served by uvicorn on 127.0.0.1, for socket-level tests.

``TestClient`` runs the app without a network, so it can never show what a browser sees when
the server drops a socket (close code 1006). :class:`LiveApp` runs the same ``create_app`` the
``serve`` command runs, on a real port, in a background thread; tests talk to it with the
``websockets`` client and ``httpx``.
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path
from types import TracebackType
from typing import Any

import httpx
import uvicorn
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from robot_adapters.fake import FakeAdapter
from server.core.protocol import Message, OperatorInput, ProtocolError, decode, encode
from server.lab.app import create_app
from server.station.loop_types import TickObserver
from server.station.settings import OperatorConfig, ServerSettings, StationConfig
from server.station.station import Station
from tests.server.fakes import ScriptedPolicy

STAFF_TOKEN = "staff-token-for-live-tests-0123456789"
WS_MAX_BYTES = 64 * 1024  # as ``blendagger serve`` configures uvicorn
ABNORMAL_CLOSURE = 1006  # what a client reports when the server drops the socket without a close frame


class LiveApp:
    """``with LiveApp(tmp_path) as live:`` the app answers on ``live.base_url`` until the block ends."""

    def __init__(self, var_dir: Path, operator: OperatorConfig | None = None) -> None:
        self.var_dir = var_dir
        self.adapter = FakeAdapter()
        self._operator = operator or OperatorConfig()
        self._stations: list[Station] = []
        settings = ServerSettings(var_dir=var_dir, staff_token=STAFF_TOKEN, scene_view=False)
        self.app = create_app(settings, self._factory)
        self._sock = socket.socket()
        self._sock.bind(("127.0.0.1", 0))
        self.port = int(self._sock.getsockname()[1])
        self.server = uvicorn.Server(
            uvicorn.Config(self.app, log_level="warning", ws_max_size=WS_MAX_BYTES, lifespan="on")
        )
        self._thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self._sock]}, daemon=True)
        self.http = httpx.Client(base_url=self.base_url, timeout=10.0)

    def _factory(self, observer: TickObserver) -> Station:
        config = StationConfig(recorder_dir=self.var_dir / "episodes", operator=self._operator)
        station = Station(config, self.adapter, ScriptedPolicy(), observer=observer)
        self._stations.append(station)
        return station

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def ws_url(self, token: str) -> str:
        return f"ws://127.0.0.1:{self.port}/ws/operator?token={token}"

    @property
    def station(self) -> Station:
        return self._stations[0]

    @property
    def staff(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {STAFF_TOKEN}"}

    def create_session(self, ttl_s: float, label: str = "alice") -> dict[str, Any]:
        """``POST /api/sessions``: the new session's id, token and expiry."""
        response = self.http.post("/api/sessions", json={"ttl_s": ttl_s, "label": label}, headers=self.staff)
        response.raise_for_status()
        created: dict[str, Any] = response.json()
        return created

    def revoke(self, session_id: str) -> None:
        self.http.delete(f"/api/sessions/{session_id}", headers=self.staff).raise_for_status()

    def __enter__(self) -> LiveApp:
        self._thread.start()
        deadline = time.monotonic() + 30.0
        while not self.server.started or getattr(self.app.state, "station", None) is None:
            if time.monotonic() > deadline or not self._thread.is_alive():
                raise RuntimeError("the live app did not start within 30 s")
            time.sleep(0.02)
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.http.close()
        self.server.should_exit = True
        self._thread.join(timeout=15.0)
        self._sock.close()


class OperatorClient:
    """One operator page over a real socket: a reader thread keeps every frame and how the socket closed.

    ``close_code`` is the code of the server's close frame, or 1006 when the connection ended
    without one (what a browser reports for a dropped socket); ``closed_at_s`` is monotonic.
    """

    def __init__(self, url: str) -> None:
        self.ws = connect(url, max_size=2**20, open_timeout=10, close_timeout=2)
        self.frames: list[Message] = []
        self.undecodable = 0
        self.close_code: int | None = None
        self.close_reason = ""
        self.closed_at_s: float | None = None
        self._closed = threading.Event()
        self._streaming = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self._streamer: threading.Thread | None = None

    def _read(self) -> None:
        try:
            while True:
                data = self.ws.recv()
                try:
                    self.frames.append(decode(data if isinstance(data, bytes) else data.encode()))
                except ProtocolError:
                    self.undecodable += 1
        except ConnectionClosed as exc:
            self.close_code = exc.rcvd.code if exc.rcvd is not None else ABNORMAL_CLOSURE
            self.close_reason = exc.rcvd.reason if exc.rcvd is not None else ""
        finally:
            self.closed_at_s = time.monotonic()
            self._closed.set()

    def send(self, frame: Message | bytes) -> bool:
        """Send one frame; False once the socket is closed."""
        try:
            self.ws.send(frame if isinstance(frame, bytes) else encode(frame))
        except ConnectionClosed:
            return False
        return True

    def stream(self, twist: tuple[float, ...], rate_hz: float = 60.0) -> None:
        """Send ``OperatorInput(twist)`` at ``rate_hz`` on a thread until the socket closes or ``stop``."""

        def run() -> None:
            seq = 0
            while self._streaming.is_set() and self.send(OperatorInput(seq=seq, twist=twist)):
                seq += 1
                time.sleep(1.0 / rate_hz)

        self._streaming.set()
        self._streamer = threading.Thread(target=run, daemon=True)
        self._streamer.start()

    def wait_for(self, cls: type[Message], timeout_s: float = 5.0, **fields: Any) -> Message:
        """The first received ``cls`` frame whose fields contain ``fields`` (substring for str)."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        while time.monotonic() < deadline:
            for message in self.frames[seen:]:
                seen += 1
                if isinstance(message, cls) and all(
                    _matches(getattr(message, k), v) for k, v in fields.items()
                ):
                    return message
            time.sleep(0.01)
        raise AssertionError(f"no {cls.__name__} with {fields} within {timeout_s} s")

    def wait_closed(self, timeout_s: float) -> bool:
        return self._closed.wait(timeout_s)

    def close(self) -> None:
        self._streaming.clear()
        if self._streamer is not None:
            self._streamer.join(timeout=2.0)
        self.ws.close()
        self._reader.join(timeout=5.0)


def _matches(value: object, wanted: object) -> bool:
    if isinstance(value, str) and isinstance(wanted, str):
        return wanted in value
    return value == wanted
