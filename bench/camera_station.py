"""Cameras in a running station: frame ages, recording cost and operator latency, with cameras on.

Runs the whole service as ``blendagger serve`` would (uvicorn + station in this process, one
operator client in a second process streaming ``OperatorInput`` at 60 Hz over the websocket, as
``bench/server_loop.py`` does) for one episode per configuration and prints, per configuration:

* capture-to-observation age of the frames the loop used, p50/p99/max (from the episode file's
  per-tick frame ages; capture = exposure for the fake camera, the state snapshot for MuJoCo);
* ticks held because a camera was stale;
* recording cost per tick: CPU time of the recorder thread (where the JPEG encoding runs) per
  tick, and the episode file's bytes per tick;
* loop thread CPU per tick and lateness p99 (what the cameras cost the loop itself);
* operator input-to-command latency p50/p99 (server receive -> ``adapter.command``).

Configurations: ``none`` (the xArm station on its SDK fake, no cameras), ``fake`` (the same with
``examples/stations/xarm_fake.toml``'s two fake 128x128 cameras), ``mujoco`` (MuJoCo Lift with
``agentview`` and ``robot0_eye_in_hand`` rendered at 128x128 through ``MujocoFrameSource``; its
staleness limit is raised to 1 s, since software rendering is slow on a machine without a GPU;
its policy is the scripted expert, inferred inline).

    MUJOCO_GL=egl .venv/bin/python bench/camera_station.py --seconds 20
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from server_loop import _OPERATOR, free_port  # the same operator client and port picking

from server.cli.station_build import build_adapter, build_cameras, build_policy
from server.cli.station_file import load_station_file, setup_from_table
from server.cli.station_setup import StationSetup, checked
from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_episode
from server.station.loop_types import TickObserver, TickStats

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ("none", "fake", "mujoco")


class Collector:
    """Wraps the app's metrics observer and keeps every tick's stats."""

    def __init__(self, inner: TickObserver) -> None:
        self.inner = inner
        self.stats: list[TickStats] = []

    def on_tick(self, stats: TickStats) -> None:
        self.inner.on_tick(stats)
        self.stats.append(stats)


def station_setup(name: str, root: Path) -> StationSetup:
    if name == "mujoco":
        setup = checked(
            setup_from_table(
                {
                    "adapter": "mujoco",
                    "policy": "scripted",
                    "mode": "blendagger",
                    "camera_stale_limit_s": 1.0,
                    # the scripted expert answers one action per request: infer it inline, in the tick
                    "broker": {"synchronous": True},
                    "cameras": [
                        {"name": "agentview", "backend": "mujoco"},
                        {"name": "wrist", "backend": "mujoco", "mujoco_camera": "robot0_eye_in_hand"},
                    ],
                }
            )
        )
    else:
        setup = load_station_file(ROOT / "examples" / "stations" / "xarm_fake.toml")
        setup = dataclasses.replace(setup, policy="scripted", cameras=setup.cameras if name == "fake" else ())
    station = dataclasses.replace(setup.station, recorder_dir=root / name)
    return dataclasses.replace(setup, station=station)


def thread_cpu_s(name: str) -> float:
    """CPU seconds used so far by this process's thread called ``name``."""
    for thread in threading.enumerate():
        if thread.name == name and thread.ident is not None:
            return time.clock_gettime(time.pthread_getcpuclockid(thread.ident))
    raise SystemExit(f"no thread named {name!r}")


def run(name: str, seconds: float, root: Path) -> dict[str, Any]:
    import uvicorn

    from server.lab.app import create_app
    from server.station.settings import ServerSettings
    from server.station.station import Station

    setup = station_setup(name, root)
    collectors: list[Collector] = []
    stations: list[Station] = []

    def factory(observer: TickObserver) -> Station:
        collector = Collector(observer)
        collectors.append(collector)
        adapter = build_adapter(setup)
        policy = build_policy(setup, adapter, None)
        station = Station(
            setup.station, adapter, policy, observer=collector, cameras=build_cameras(setup, adapter)
        )
        stations.append(station)
        return station

    port = free_port()
    settings = ServerSettings(port=port, var_dir=root / "var", staff_token="bench-staff-token-0123456789")
    app = create_app(settings, factory)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    threading.Thread(target=server.run, daemon=True).start()
    operator: subprocess.Popen[bytes] | None = None
    try:
        while getattr(app.state, "ready", False) is not True:
            time.sleep(0.1)
        station = stations[0]
        token = app.state.auth.create_operator_session(
            setup.station.station_id, ttl_s=3600, label="bench"
        ).token
        operator = subprocess.Popen(
            [
                sys.executable,
                "-c",
                _OPERATOR,
                f"ws://127.0.0.1:{port}/ws/operator?token={token}",
                "60",
                str(seconds + 30),
            ],
            env=dict(os.environ, PYTHONPATH=str(ROOT)),
        )
        while station.sessions.controller_id() is None:
            time.sleep(0.05)
        station.start_episode(
            episode_id=name, task="lift", seed=0, source=EpisodeSource.COLLECTION, metadata={}
        )
        begin = len(collectors[0].stats)
        cpu_before = thread_cpu_s("recorder")
        time.sleep(seconds)
        summary = station.stop_episode()
        cpu_s = thread_cpu_s("recorder") - cpu_before
        stats = [s for s in collectors[0].stats[begin:] if s.in_episode]
    finally:
        if operator is not None:
            operator.terminate()
        server.should_exit = True
        time.sleep(1.5)
    episode = read_episode(summary.path)
    return {"episode": episode, "stats": stats, "recorder_cpu_s": cpu_s, "bytes": summary.path.stat().st_size}


def report(name: str, result: dict[str, Any]) -> None:
    episode, stats = result["episode"], result["stats"]
    n = episode.n_ticks
    print(f"\n== {name}: {n} ticks, cameras {list(episode.header.camera_keys) or 'none'}")
    if episode.header.camera_keys:
        ages_ms = np.concatenate([episode.image_age_s[k] for k in episode.header.camera_keys]) * 1000.0
        print(
            f"frame age (capture -> observation) ms  p50 {np.percentile(ages_ms, 50):.1f}  "
            f"p99 {np.percentile(ages_ms, 99):.1f}  max {ages_ms.max():.1f}"
        )
        stale = int(episode.footer.metadata.get("camera_stale_ticks", 0)) if episode.footer else 0
        print(f"ticks held for a stale camera: {stale}")
    print(
        f"recording per tick: recorder thread CPU {result['recorder_cpu_s'] / n * 1000:.3f} ms, "
        f"file {result['bytes'] / n:,.0f} bytes"
    )
    cpu_ms = np.array([s.work_usage.cpu_s for s in stats]) * 1000.0
    late_ms = np.array([max(0.0, s.lateness_s) for s in stats]) * 1000.0
    print(
        f"loop thread CPU per tick ms  p50 {np.percentile(cpu_ms, 50):.3f}  "
        f"p99 {np.percentile(cpu_ms, 99):.3f}; "
        f"lateness ms p50 {np.percentile(late_ms, 50):.3f}  p99 {np.percentile(late_ms, 99):.3f}"
    )
    inputs_ms = np.array([s.input_to_command_s for s in stats if s.input_to_command_s is not None]) * 1000.0
    if inputs_ms.size:
        print(
            f"operator input -> command ms  p50 {np.percentile(inputs_ms, 50):.2f}  "
            f"p99 {np.percentile(inputs_ms, 99):.2f}  (n={inputs_ms.size})"
        )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="episode length per configuration")
    parser.add_argument("--configs", nargs="+", choices=CONFIGS, default=list(CONFIGS))
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    sys.setswitchinterval(0.001)  # as blendagger serve does
    import tempfile

    root = Path(tempfile.mkdtemp(prefix="bench-camera-station-"))
    print(f"episodes in {root}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    for name in args.configs:
        report(name, run(name, args.seconds, root))
    return 0


if __name__ == "__main__":
    sys.exit(main())
