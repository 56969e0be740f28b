"""Issue 16's must-show, end to end through the commands a lab runs: ``blendagger serve --station
examples/stations/xarm_fake.toml`` (the xArm on its SDK fake, two fake 128x128 cameras) with the
small visual policy (``cpu-visual``) served by a separate ``blendagger worker`` process over TCP
with an API key.

The test makes its own training data: teleoperated episodes on the same station file (an
in-process station with a scripted operator input, the arm's own scripted policy holding still),
trains a tiny ``cpu-visual`` checkpoint on them (``blendagger train``, a few steps), starts the
worker and the server as subprocesses, starts and stops an episode over REST, and reads the
episode file: the camera frames are in order (their pixel stamps count up), every tick that moved
the robot used frames younger than the limit, and the policy received the frames: the checkpoint
needs both ``*_image`` keys at 128x128 (the worker refuses an observation without them, checked
here directly), and the episode's chunks came from that checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from policy_worker.client import RemotePolicy  # the worker's client (no torch in it)
from policy_worker.errors import RemotePolicyError
from robot_adapters.cameras import read_stamp
from server.cli.station_build import build_adapter, build_cameras, build_policy
from server.cli.station_file import load_station_file
from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_episode
from server.core.protocol import OperatorInput
from server.station.operator_session import ClientInfo
from server.station.station import Station

ROOT = Path(__file__).resolve().parents[2]
STATION_FILE = ROOT / "examples" / "stations" / "xarm_fake.toml"
STAFF = "visual-station-staff-token-0123456789"
API_KEY = "visual-worker-key-0123456789abcdef"
CAMERA_KEYS = ("external_image", "wrist_image")
N_DEMOS = 3
LIMIT_S = 0.1  # the station file's default: three periods at 30 Hz
MIN_POLICY_TICKS = 30  # more than the primed chunk's 16 actions: chunks arrived in real time


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def _blendagger() -> list[str]:
    return [sys.executable, "-m", "server.cli.main"]


def _teleop_demos(out: Path) -> None:
    """Teleoperated episodes on the station file with a scripted operator (x, then y, then z)."""
    setup = load_station_file(STATION_FILE)
    setup = dataclasses.replace(
        setup, policy="scripted", station=dataclasses.replace(setup.station, recorder_dir=out)
    )
    assert setup.station.mode == "teleop"
    adapter = build_adapter(setup)
    station = Station(
        setup.station, adapter, build_policy(setup, adapter, None), cameras=build_cameras(setup, adapter)
    )
    client = ClientInfo("scripted-operator", "scripted operator", "operator")
    with station:
        station.sessions.connect(client)
        assert station.sessions.claim(client.client_id)
        for number in range(N_DEMOS):
            station.start_episode(
                episode_id=f"demo-{number}", task="lift", seed=number, source=EpisodeSource.DEMO, metadata={}
            )
            done = threading.Event()
            sign = 1.0 if number % 2 == 0 else -1.0

            def operate(sign: float = sign, done: threading.Event = done) -> None:
                seq, start = 0, time.monotonic()
                while not done.is_set():
                    t = time.monotonic() - start
                    axis = min(2, int(t / 0.7))
                    twist = [0.0] * 6
                    twist[axis] = 0.6 * sign
                    value = OperatorInput(seq=seq, twist=tuple(twist), gripper=-1.0)
                    station.submit_operator_input(client.client_id, value)
                    seq += 1
                    time.sleep(1 / 60)

            thread = threading.Thread(target=operate, daemon=True)
            thread.start()
            time.sleep(2.2)
            done.set()
            thread.join()
            summary = station.stop_episode("success")
            assert summary.n_ticks >= 30


def _train(demos: Path, out: Path) -> Path:
    command = [*_blendagger(), "train", "--preset", "cpu-visual", "--data-dirs", str(demos)]
    command += ["--output-dir", str(out), "--num-steps", "4", "--batch-size", "8", "--torch-threads", "1"]
    result = subprocess.run(
        [*command, "--no-progress"], cwd=ROOT, capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stderr[-3000:]
    lines = [line for line in result.stdout.splitlines() if line.startswith("checkpoint:")]
    return Path(lines[-1].split(":", 1)[1].strip()) if lines else out


def _wait_http(url: str, timeout_s: float, process: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert process.poll() is None, f"the process serving {url} exited with {process.returncode}"
        try:
            with urllib.request.urlopen(url, timeout=1.0):
                return
        except urllib.error.HTTPError:
            return  # it answers (503 while degraded is an answer)
        except OSError:
            time.sleep(0.25)
    raise AssertionError(f"{url} did not answer within {timeout_s} s")


def _metric(base: str, name: str) -> float:
    """One unlabelled sample of the server's ``/metrics`` (0 before it is first counted)."""
    with urllib.request.urlopen(f"{base}/metrics", timeout=30.0) as reply:
        text = reply.read().decode()
    for line in text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[1])
    return 0.0


def _rest(base: str, method: str, path: str, body: dict[str, Any] | None = None) -> dict[str, Any]:
    data = json.dumps(body).encode() if body is not None else None
    request = urllib.request.Request(f"{base}{path}", data=data, method=method)
    request.add_header("Authorization", f"Bearer {STAFF}")
    request.add_header("content-type", "application/json")
    with urllib.request.urlopen(request, timeout=30.0) as reply:
        answer: dict[str, Any] = json.loads(reply.read())
        return answer


@pytest.fixture
def processes() -> Iterator[list[subprocess.Popen[bytes]]]:
    started: list[subprocess.Popen[bytes]] = []
    yield started
    for process in reversed(started):  # the server first, then the worker
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def test_serve_xarm_fake_with_a_visual_worker_records_frames_the_policy_used(
    tmp_path: Path, processes: list[subprocess.Popen[bytes]]
) -> None:
    demos = tmp_path / "demos"
    _teleop_demos(demos)
    checkpoint = _train(demos, tmp_path / "checkpoints" / "visual")
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["info"]["preset"] == "cpu-visual"
    assert sorted(config["layout"]["image_keys"]) == list(CAMERA_KEYS)

    key_file = tmp_path / "worker.key"
    key_file.write_text(API_KEY + "\n", encoding="utf-8")
    key_file.chmod(0o600)
    worker_port, server_port = _free_port(), _free_port()
    env = {**os.environ, "BLENDAGGER_STAFF_TOKEN": STAFF, "BLENDAGGER_WORKER_API_KEY": API_KEY}
    worker_log = (tmp_path / "worker.log").open("wb")
    worker = subprocess.Popen(
        [
            *_blendagger(),
            *("worker", "--checkpoint", str(checkpoint), "--port", str(worker_port)),
            *("--api-key-file", str(key_file), "--infer-threads", "1"),
        ],
        cwd=ROOT,
        env={k: v for k, v in env.items() if k != "BLENDAGGER_WORKER_API_KEY"},  # the key is the file's
        stdout=worker_log,
        stderr=subprocess.STDOUT,
    )
    processes.append(worker)
    episodes = tmp_path / "episodes"
    server_log = (tmp_path / "server.log").open("wb")
    server = subprocess.Popen(
        [
            *_blendagger(),
            *("serve", "--station", str(STATION_FILE), "--mode", "blendagger"),
            *("--worker.url", f"ws://127.0.0.1:{worker_port}", "--port", str(server_port)),
            *("--var-dir", str(tmp_path / "var"), "--recorder-dir", str(episodes)),
        ],
        cwd=ROOT,
        env=env,  # the station file names api_key_env = BLENDAGGER_WORKER_API_KEY
        stdout=server_log,
        stderr=subprocess.STDOUT,
    )
    processes.append(server)
    base = f"http://127.0.0.1:{server_port}"
    _wait_http(f"{base}/healthz", timeout_s=150.0, process=server)

    # The worker needs the frames: an observation without them (or smaller ones) is refused.

    with RemotePolicy(f"ws://127.0.0.1:{worker_port}", api_key=API_KEY, timeout_s=30.0) as remote:
        shapes = remote.spec.observation_shapes
        assert shapes["external_image"] == shapes["wrist_image"] == (128, 128, 3)
        low_dim = {k: np.zeros((2, *s), np.float32) for k, s in shapes.items() if k not in CAMERA_KEYS}
        with pytest.raises(
            RemotePolicyError, match=r"missing observation keys \['external_image', 'wrist_image'\]"
        ):
            remote.infer_stacked(low_dim)
        checkpoint_id = remote.spec.checkpoint_id

    started = _rest(base, "POST", "/api/station/episode/start", {"episode_id": "visual-1"})
    assert started["episode_id"] == "visual-1"
    # Wait for ticks the policy drove, not for wall time: on a loaded CPU a chunk can arrive after
    # its whole horizon (16 ticks, 533 ms) and the robot holds (a correct, recorded hold), so a
    # fixed episode length measured this machine's speed rather than whether frames reached it.
    deadline = time.monotonic() + 90.0
    while True:
        state = _rest(base, "GET", "/api/station")
        driven = state["episode_tick"] - _metric(base, "blendagger_ticks_without_policy_action_total")
        if (state["episode_tick"] >= 90 and driven >= MIN_POLICY_TICKS) or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    summary = _rest(base, "POST", "/api/station/episode/stop", {})
    assert summary["n_ticks"] >= 90, (summary, state)

    episode = read_episode(Path(summary["path"]))
    assert episode.header.camera_keys == CAMERA_KEYS and episode.header.metadata["cameras"] == [
        "external",
        "wrist",
    ]
    for key in CAMERA_KEYS:
        numbers = np.array([read_stamp(image).number for image in episode.observation[key]])
        assert np.all(np.diff(numbers) >= 0), f"{key}: frames out of order"
        assert numbers[-1] - numbers[0] >= 60  # about one new frame per tick at 30 Hz
    holding = episode.columns["holding"].astype(bool)
    ages = np.stack([episode.image_age_s[k] for k in CAMERA_KEYS], axis=1)  # (T, 2) seconds
    assert ages[~holding].max() <= LIMIT_S
    # The policy received the frames: every chunk came from the image checkpoint.
    used = episode.columns["policy_available"].astype(bool)
    print(f"ticks {episode.n_ticks}, with a policy action {used.sum()}, frame ages max {ages.max():.3f} s")
    assert episode.footer is not None
    latency = _metric(base, "blendagger_policy_latency_seconds_sum") / max(
        1.0, _metric(base, "blendagger_policy_latency_seconds_count")
    )
    assert used.sum() >= MIN_POLICY_TICKS, (
        f"only {used.sum()} of {episode.n_ticks} ticks had a policy action; holds: "
        f"{episode.footer.metadata['hold_reasons']}, mean inference latency {latency:.3f} s; worker log: "
        + (tmp_path / "worker.log").read_text(errors="replace")[-2000:]
    )
    assert episode.header.metadata["checkpoint_id"] == checkpoint_id
    assert episode.footer is not None and episode.footer.metadata["checkpoint_ids"] == [checkpoint_id]
