"""A live blendagger server with the MuJoCo adapter and Debian's headless Chromium.

Shared by the browser tests (``tests/browser``) and ``bench/browser_latency.py``. The server
is the real app (``server.lab.app.create_app``) served by uvicorn on a free loopback port, with
the 3D view on another; the policy is :class:`StillPolicy` (a real policy that asks for no
motion, so any motion of the end effector comes from the operator). The adapter records the
wall-clock time of every command it sends (:class:`RecordingMujocoAdapter`).
"""

from __future__ import annotations

import shutil
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from robot_adapters.base import SentCommand
from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
from server.core.policy import ActionChunk, Observation, Policy, PolicySpec

CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)
STATION_ID = "browser-test"
STAFF_TOKEN = "browser-test-staff-token"


def chromium_path() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class StillPolicy(Policy):
    """Always asks for no motion with full confidence (the gripper stays open)."""

    def __init__(self, observation_shapes: dict[str, tuple[int, ...]], horizon: int = 16) -> None:
        self._spec = PolicySpec(
            action_dim=7,
            horizon=horizon,
            n_action_steps=8,
            obs_history=1,
            observation_shapes=observation_shapes,
            name="still",
        )

    @property
    def spec(self) -> PolicySpec:
        return self._spec

    def infer(self, history: list[Observation]) -> ActionChunk:
        actions = np.zeros((self._spec.horizon, 7))
        actions[:, 6] = -1.0
        return ActionChunk(actions=actions, confidence=1.0)

    def confidence(self, observation: Observation) -> float:
        return 1.0


class RecordingMujocoAdapter(MujocoAdapter):
    """The MuJoCo adapter, keeping (wall time in ms, sent action) of each command."""

    def __init__(self, config: MujocoConfig | None = None) -> None:
        super().__init__(config)
        self.commands: list[tuple[float, npt.NDArray[np.float64]]] = []
        self._commands_lock = threading.Lock()

    def command(self, action: Any) -> SentCommand:
        sent = super().command(action)
        with self._commands_lock:
            self.commands.append((time.time() * 1000.0, np.array(sent.action, copy=True)))
            del self.commands[:-4000]
        return sent

    def commands_since(self, t_ms: float) -> list[tuple[float, npt.NDArray[np.float64]]]:
        with self._commands_lock:
            return [c for c in self.commands if c[0] >= t_ms]


@dataclass
class LiveServer:
    base_url: str
    app: Any
    adapter: RecordingMujocoAdapter
    operator_token: str

    @property
    def station(self) -> Any:
        return self.app.state.station

    @property
    def scene_view(self) -> Any:
        return self.app.state.scene_view

    def operator_url(self, token: str | None = None, **params: str) -> str:
        """The operator link; the 3D view is off unless ``scene`` is given (software WebGL is slow),
        and kept at full quality however slow the page (``degrade=off``) unless ``degrade=""``."""
        query = {
            "token": self.operator_token if token is None else token,
            "scene": "off",
            "degrade": "off",
            **params,
        }
        from urllib.parse import urlencode

        return f"{self.base_url}/?{urlencode({k: v for k, v in query.items() if v})}"

    def scene_url(self) -> str:
        view = self.scene_view
        return "" if view is None else str(view.url)

    def new_operator_token(self) -> str:
        created = self.app.state.auth.create_operator_session(STATION_ID, ttl_s=600.0, label="playwright")
        return str(created.token)


@contextmanager
def live_server(var_dir: Path, task: str = "lift", scene_view: bool = True) -> Iterator[LiveServer]:
    """The app on a free port with the MuJoCo adapter; stopped on exit."""
    import uvicorn

    from server.lab.app import create_app
    from server.station.loop_types import TickObserver
    from server.station.settings import OperatorConfig, ServerSettings, StationConfig
    from server.station.station import Station

    adapter = RecordingMujocoAdapter(MujocoConfig(task=task))
    port = free_port()
    settings = ServerSettings(
        host="127.0.0.1",
        port=port,
        var_dir=var_dir,
        staff_token=STAFF_TOKEN,
        scene_view=scene_view,
        scene_view_port=free_port(),
    )

    def factory(observer: TickObserver) -> Station:
        adapter.connect()
        # Warm up before the loop owns the adapter: in a fresh virtual environment robosuite's
        # numba kernels compile on the first reset/step (seconds on a 2-core CPU), which would
        # otherwise stall the first snapshots the page waits for.
        adapter.reset(0)
        for _ in range(3):
            adapter.command(np.zeros(7))
        adapter.observe()
        config = StationConfig(
            station_id=STATION_ID,
            recorder_dir=var_dir / "episodes",
            operator=OperatorConfig(default_task=task),
        )
        policy = StillPolicy(dict(adapter.spec.observation_shapes))
        return Station(config, adapter, policy, observer=observer)

    app = create_app(settings, factory)
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", ws_max_size=65536)
    )
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 120.0
    while getattr(app.state, "station", None) is None or not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            server.should_exit = True
            raise RuntimeError("the blendagger server did not start within 120 s")
        time.sleep(0.1)
    token = app.state.auth.create_operator_session(STATION_ID, ttl_s=600.0, label="playwright").token
    try:
        yield LiveServer(f"http://127.0.0.1:{port}", app, adapter, token)
    finally:
        server.should_exit = True
        thread.join(timeout=30.0)


@contextmanager
def chromium() -> Iterator[Any]:
    """A Playwright Chromium browser (Debian's binary; Playwright downloads nothing)."""
    from playwright.sync_api import sync_playwright

    path = chromium_path()
    if path is None:
        raise RuntimeError("chromium is not installed (apt-get install -y chromium)")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=path, args=list(CHROMIUM_ARGS))
        try:
            yield browser
        finally:
            browser.close()


def is_local(url: str) -> bool:
    from urllib.parse import urlparse

    parsed = urlparse(url)
    if parsed.scheme in ("data", "blob", "about"):
        return True
    return parsed.hostname in ("127.0.0.1", "localhost", "::1")


def block_remote_requests(context: Any) -> list[str]:
    """Abort every request that leaves the machine; returns the list it fills with their URLs."""
    attempted: list[str] = []

    def handle(route: Any) -> None:
        url = route.request.url
        if is_local(url):
            route.continue_()
        else:
            attempted.append(url)
            route.abort()

    context.route("**/*", handle)
    return attempted


def save_screenshot(page: Any, path: Path, full_page: bool = False) -> bool:
    """A screenshot for people to look at, never a check: a page drawing WebGL in software on a
    loaded 2-core machine can miss the compositor frame a screenshot waits for. On a timeout the
    reason is written beside the path and ``False`` returned; what the test checks is unaffected."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    try:
        page.screenshot(path=str(path), full_page=full_page, timeout=45_000)
        return True
    except PlaywrightTimeout as exc:
        path.with_suffix(".txt").write_text(f"no screenshot: {exc}\n")
        return False
