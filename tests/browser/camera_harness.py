"""A live server of ``examples/stations/xarm_fake.toml``: the xArm adapter on its SDK fake, two fake
128x128 cameras (external, wrist) and the station file's scripted policy (the arm holds still:
teleop). The real app on uvicorn on a free loopback port, the 3D view of the xArm7 on another.

The fake cameras' frame sources are kept, so a test can pause or fail one as an unplugged or
frozen camera would. The staleness limit is raised from the default three control periods to
``STALE_LIMIT_S``: Chromium, uvicorn and the 30 Hz loop share this 2-core machine, and a
starved capture thread must not look like a stopped camera.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlencode

from robot_adapters.cameras import FakeFrameSource, ThreadedCamera, make_frame_source
from tests.browser.harness import free_port

STATION_FILE = Path(__file__).resolve().parents[2] / "examples" / "stations" / "xarm_fake.toml"
STAFF_TOKEN = "camera-browser-staff-token-0123456789"
STALE_LIMIT_S = 0.3


@dataclass
class CameraServer:
    base_url: str
    app: Any
    sources: dict[str, FakeFrameSource]
    operator_token: str

    @property
    def station(self) -> Any:
        return self.app.state.station

    def operator_url(self, **params: str) -> str:
        # degrade=off: the camera tests measure the camera path, not the slow-computer ladder
        query = {"token": self.operator_token, "scene": "off", "degrade": "off", **params}
        return f"{self.base_url}/?{urlencode(query)}"

    def new_operator_token(self) -> str:
        station_id = self.station.config.station_id
        return str(self.app.state.auth.create_operator_session(station_id, ttl_s=600.0, label="pw").token)


@contextmanager
def camera_server(
    var_dir: Path, scene_view: bool = False, camera_size_px: tuple[int, int] | None = None
) -> Iterator[CameraServer]:
    """The xarm_fake station with its two fake cameras (``camera_size_px``: (width, height) instead
    of the file's 128x128), served until the block ends."""
    import uvicorn

    from server.cli.station_build import build_adapter, build_policy
    from server.cli.station_file import load_station_file
    from server.lab.app import create_app
    from server.station.camera_hub import CameraHub
    from server.station.loop_types import TickObserver
    from server.station.station import Station

    setup = load_station_file(STATION_FILE)
    port = free_port()
    setup = dataclasses.replace(
        setup,
        policy="scripted",
        station=dataclasses.replace(
            setup.station, recorder_dir=var_dir / "episodes", camera_stale_limit_s=STALE_LIMIT_S
        ),
        server=dataclasses.replace(
            setup.server,
            host="127.0.0.1",
            port=port,
            var_dir=var_dir / "var",
            staff_token=STAFF_TOKEN,
            scene_view=scene_view,
            scene_view_port=free_port(),
        ),
    )
    if camera_size_px is not None:
        width, height = camera_size_px
        resized = tuple(dataclasses.replace(c, width_px=width, height_px=height) for c in setup.cameras)
        setup = dataclasses.replace(setup, cameras=resized)
    sources = {c.name: make_frame_source(c.frame_source_config()) for c in setup.cameras}
    cameras = [ThreadedCamera(sources[c.name], c.capture_config()) for c in setup.cameras]
    adapter = build_adapter(setup)
    policy = build_policy(setup, adapter, None)

    def factory(observer: TickObserver) -> Station:
        hub = CameraHub(cameras, setup.station.camera_stale_s)
        return Station(setup.station, adapter, policy, observer=observer, cameras=hub)

    app = create_app(setup.server, factory)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, name="uvicorn-cameras", daemon=True)
    thread.start()
    deadline = time.monotonic() + 60.0
    while getattr(app.state, "station", None) is None or not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            server.should_exit = True
            raise RuntimeError("the camera station's server did not start within 60 s")
        time.sleep(0.05)
    station_id = app.state.station.config.station_id
    token = app.state.auth.create_operator_session(station_id, ttl_s=600.0, label="playwright").token
    fakes = {name: s for name, s in sources.items() if isinstance(s, FakeFrameSource)}
    try:
        yield CameraServer(f"http://127.0.0.1:{port}", app, fakes, token)
    finally:
        server.should_exit = True
        thread.join(timeout=30.0)
