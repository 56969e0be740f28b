"""Replay issue 13's attack on the running service: what it sustains, and what it costs the loop.

Serves the real app (``create_app``, uvicorn on 127.0.0.1, as ``blendagger serve`` does) with the
fake adapter (or ``--adapter mujoco``, MuJoCo Lift) and an in-process scripted expert as the
policy, starts an episode steered by one honest operator at ``--input-hz`` (its own process),
measures a quiet baseline, then runs one attacker process per class for ``--seconds``, each as
fast as the server lets it (closed loops, bounded buffers):

- ``frames``: hostile operator frames (the attack's two, mutations of valid frames of every message
  type), in batches of ``BATCH`` that each end with a ping round trip (the rate the server handles);
- ``flood``: the same frames with no round trips, as fast as the socket takes them (open loop);
- ``rest``: malformed REST requests (ids >= 2**63, NaN/Infinity/1e400 bodies, deep nesting, bad JSON, NULs);
- ``revoke``: create a session, connect, steer, revoke, time the close, try the revoked token again;
- ``oversize``: frames over the operator limit (typed error) and over the websocket limit (close 1009).

Prints frames/s and requests/s sustained (client side, and frames the server refused per its
``/metrics``), the loop's lateness p50/p99/max and ticks late by more than half a period (from the
station's tick stats, baseline vs attack), the honest operator's input-to-command latency and the
share of ticks that applied its input, every 5xx, every socket closed without a close frame
(1006), and revocation-to-close latency. Loopback only; not a timed test.

    .venv/bin/python bench/attack.py --seconds 30
    MUJOCO_GL=egl .venv/bin/python bench/attack.py --adapter mujoco --seconds 30
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.core import protocol as p

STAFF_TOKEN = "bench-attack-staff-token-0123456789"
CLASSES = ("frames", "flood", "rest", "revoke", "oversize")
ABNORMAL_CLOSURE = 1006

# ----------------------------------------------------------------------------- attack material


def attack_frames(n_mutations: int = 400, seed: int = 13) -> list[bytes]:
    """The attack's hostile frames, then seeded byte mutations of valid frames of every message type."""
    array = {b"__ndarray__": True, b"data": b"", b"dtype": "<f8"}
    frames = [
        p.packb({"type": "operator_input", "v": 1, "seq": 1, "twist": {**array, b"shape": [math.inf]}}),
        p.packb(
            {
                "type": "operator_input",
                "v": 1,
                "twist": [0.0] * 6,
                "seq": {b"__npgeneric__": True, b"data": 2**63, b"dtype": "<i8"},
            }
        ),
        p.packb(
            {
                "type": "infer",
                "v": 1,
                "request_id": 1,
                "observation": {"x": {**array, b"shape": [2**62, 2**62]}},
            }
        ),
        p.packb({"type": "operator_input", "v": 1, "seq": 2**64 - 1, "twist": [0.0] * 6}),
        p.packb({"type": "operator_input", "v": 1, "seq": 1, "twist": [math.nan] * 6}),
        p.packb({"type": "operator_command", "v": 1, "action": "self_destruct"}),
        p.packb({"type": "x" * 3000, "v": 1}),
        b"\x91" * 4000,
        b"\xc1",
        b"",
    ]
    observation = {"robot0_eef_pos": np.zeros((2, 3), np.float32)}
    valid = [
        p.OperatorInput(seq=1, twist=(0.1,) * 6),
        p.OperatorCommand(p.OperatorAction.PING),
        p.InferRequest(1, observation),
        p.ConfidenceRequest(2, {"robot0_eef_pos": np.zeros(3)}),
        p.LoadRequest(3, "../../../../etc/passwd"),
        p.ErrorMessage(p.ErrorCode.INTERNAL, "x"),
        p.ServerMetadata("a", "b", 7, 16, 8, 2, {"x": (3,)}),
    ]
    encoded = [p.encode(m) for m in valid]
    rng = np.random.default_rng(seed)
    for i in range(n_mutations):
        frame = bytearray(encoded[i % len(encoded)])
        for _ in range(int(rng.integers(1, 4))):
            at = int(rng.integers(0, len(frame)))
            if rng.random() < 0.5:
                frame[at] = int(rng.integers(0, 256))
            else:
                frame[at:at] = rng.bytes(int(rng.integers(1, 9)))
        frames.append(bytes(frame))
    return frames


def _deep(depth: int) -> Any:
    value: Any = 0
    for _ in range(depth):
        value = {"a": value}
    return value


def rest_requests() -> list[tuple[str, str, dict[str, Any]]]:
    """(method, path, httpx keyword arguments): malformed requests that must each get a 4xx."""
    big, huge = str(2**63), str(2**64)
    raw = {"headers": {"content-type": "application/json"}}
    requests: list[tuple[str, str, dict[str, Any]]] = [
        ("GET", f"/api/experiments/{big}", {}),
        ("GET", f"/api/rounds/{huge}", {}),
        ("GET", f"/api/jobs/{big}/log", {}),
        ("GET", f"/api/lineages/{big}/rounds", {}),
        ("GET", f"/api/checkpoints/{huge}", {}),
        ("GET", f"/api/episodes?round_id={big}", {}),
        ("GET", "/api/episodes/%00", {}),
        ("GET", "/api/episodes/" + "x" * 5000, {}),
        ("GET", "/api/sessions/%ff%fe", {}),
        ("POST", "/api/station/mode", {"content": b'{"mode": NaN}', **raw}),
        ("POST", "/api/station/mode", {"json": {"mode": "x" * 100_000}}),
        ("POST", "/api/station/episode/start", {"content": b'{"seed": Infinity}', **raw}),
        ("POST", "/api/station/episode/start", {"content": b'{"seed": 1e400}', **raw}),
        ("POST", "/api/station/episode/start", {"json": {"seed": 2**64}}),
        ("POST", "/api/station/episode/start", {"json": {"seed": -1}}),
        ("POST", "/api/station/episode/start", {"json": {"episode_id": "a\u0000b"}}),
        ("POST", "/api/station/episode/start", {"json": {"episode_id": "x" * 100_000}}),
        ("POST", "/api/station/episode/start", {"json": {"metadata": _deep(400)}}),
        ("POST", "/api/station/episode/start", {"content": b"{", **raw}),
        ("POST", f"/api/rounds/{big}/episodes", {"json": {"metadata": {"n": 10**30}}}),
        (
            "POST",
            "/api/experiments",
            {"content": b'{"name": "x", "task": "lift", "n_subtasks": 1e400}', **raw},
        ),
        ("POST", "/api/experiments", {"content": b"[" * 5000, **raw}),
        ("PATCH", f"/api/experiments/{big}", {"json": {"name": None}}),
        ("POST", "/api/sessions", {"content": b'{"ttl_s": NaN}', **raw}),
        ("POST", "/api/sessions", {"json": {"ttl_s": -1}}),
        ("PUT", "/api/episodes/nope/label", {"content": b'{"label": Infinity}', **raw}),
        ("POST", "/api/checkpoints", {"json": {"path": "../../../../etc/passwd"}}),
        ("DELETE", f"/api/sessions/{'%00' * 40}", {}),
    ]
    unauthenticated = [("POST", "/api/station/emergency-stop", {"headers": {"authorization": "Bearer nope"}})]
    return requests + unauthenticated


# ----------------------------------------------------------------------------- client processes


class Socket:
    """One operator socket; a thread reads what the server sends, keeps the last pong and the close."""

    def __init__(self, port: int, token: str) -> None:
        from websockets.sync.client import connect

        url = f"ws://127.0.0.1:{port}/ws/operator?token={token}"
        self.ws = connect(url, max_size=2**22, open_timeout=10, close_timeout=2)
        self.code: int | None = None
        self.closed_at_s = math.inf
        self.pong = -1.0
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        try:
            while True:
                message = p.decode(self.ws.recv())  # type: ignore[arg-type]
                if isinstance(message, p.Ack) and message.detail.startswith("pong "):
                    self.pong = float(message.detail.split()[1])
        except Exception as exc:
            rcvd = getattr(exc, "rcvd", None)
            self.code = rcvd.code if rcvd is not None else ABNORMAL_CLOSURE
            self.closed_at_s = time.monotonic()

    def send(self, frame: bytes) -> bool:
        try:
            self.ws.send(frame)
        except Exception:
            return False
        return True

    def round_trip(self, n: int, timeout_s: float = 10.0) -> bool:
        """PING ``n`` and wait for its pong: every frame sent before it has been handled."""
        if not self.send(p.encode(p.OperatorCommand(p.OperatorAction.PING, client_time_ms=float(n)))):
            return False
        deadline_s = time.monotonic() + timeout_s
        while self.pong != n and self.code is None and time.monotonic() < deadline_s:
            time.sleep(0.0005)
        return self.pong == n

    def wait_closed(self, until_s: float) -> int:
        while self.code is None and time.monotonic() < until_s:
            time.sleep(0.001)
        return self.code or 0

    def close(self) -> int:
        """Close (if the server has not) and return the close code the server sent, if any."""
        self.ws.close()
        self.wait_closed(time.monotonic() + 1.0)
        return self.code or 1000


BATCH = 50  # hostile frames between two pings: what may be in flight, unhandled


def stream_honest(port: int, token: str, deadline_s: float, out: dict[str, Any]) -> None:
    """Claim the lease and steer at $INPUT_HZ until the deadline."""
    rate_hz = float(os.environ.get("INPUT_HZ", "60"))
    sock = Socket(port, token)
    sock.send(p.encode(p.OperatorCommand(p.OperatorAction.CLAIM)))
    while time.monotonic() < deadline_s and sock.code is None:
        a = 0.6 * math.sin(time.monotonic() - out["start_s"])
        sock.send(p.encode(p.OperatorInput(seq=out["sent"], twist=(a, -a, 0.5 * a, 0.0, 0.0, 0.0))))
        out["sent"] += 1
        time.sleep(max(0.0, out["start_s"] + out["sent"] / rate_hz - time.monotonic()))
    out["closes"] = {sock.close(): 1}


def stream_hostile(kind: str, port: int, token: str, deadline_s: float, out: dict[str, Any]) -> None:
    """``frames``: hostile frames; ``oversize``: 8 kB frames (over the operator limit) and, every
    20th batch, one of 200 kB (over the websocket layer's), after which the client waits for the close.
    Batches of ``BATCH`` frames each end with a ping round trip, so nothing piles up in buffers.
    ``flood``: hostile frames with no round trips."""
    closes: Counter[int] = Counter()
    frames = [b"\x00" * 8_000] if kind == "oversize" else attack_frames()
    sock = Socket(port, token)
    batch = 0
    while time.monotonic() < deadline_s:
        batch += 1
        if kind == "flood":  # no round trip: whatever the buffers take; closed as a flood, again
            if sock.send(frames[out["sent"] % len(frames)]):
                out["sent"] += 1
            else:
                closes[sock.close()] += 1
                sock = Socket(port, token)
            continue
        if kind == "oversize" and batch % 20 == 0:
            sock.send(b"\x00" * 200_000)
            closes[sock.wait_closed(time.monotonic() + 5.0)] += 1
            sock.close()
            sock = Socket(port, token)
            continue
        for i in range(BATCH):
            sock.send(frames[(out["sent"] + i) % len(frames)])
        if not sock.round_trip(batch):
            closes[sock.close()] += 1
            sock = Socket(port, token)
            continue
        out["sent"] += BATCH
    closes[sock.close()] += 1
    out["closes"] = dict(closes)


def send_rest(port: int, deadline_s: float, out: dict[str, Any]) -> None:
    import httpx

    statuses: Counter[int] = Counter()
    server_errors: Counter[str] = Counter()
    plan = rest_requests()
    staff = {"authorization": f"Bearer {STAFF_TOKEN}"}
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=staff, timeout=10.0) as http:
        while time.monotonic() < deadline_s:
            method, path, kwargs = plan[out["sent"] % len(plan)]
            status = http.request(method, path, **kwargs).status_code
            statuses[status] += 1
            if status >= 500:
                server_errors[f"{method} {path[:60]}"] += 1
            out["sent"] += 1
    out["statuses"] = dict(statuses)
    out["server_errors"] = dict(server_errors)


def revoke_sessions(port: int, deadline_s: float, out: dict[str, Any]) -> None:
    """Create, connect, steer, revoke, time the close; then try the revoked token again."""
    import httpx

    latencies: list[float] = []
    closes: Counter[int] = Counter()
    again: Counter[int] = Counter()
    staff = {"authorization": f"Bearer {STAFF_TOKEN}"}
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=staff, timeout=10.0) as http:
        while time.monotonic() < deadline_s:
            created = http.post("/api/sessions", json={"ttl_s": 600, "label": "attacker"}).json()
            sock = Socket(port, created["token"])
            sock.send(p.encode(p.OperatorCommand(p.OperatorAction.CLAIM)))
            for seq in range(3):
                sock.send(p.encode(p.OperatorInput(seq=seq, twist=(0.9, 0.0, 0.0, 0.0, 0.0, 0.0))))
            revoked_s = time.monotonic()
            http.delete(f"/api/sessions/{created['id']}")
            sock.wait_closed(revoked_s + 5.0)
            latencies.append(sock.closed_at_s - revoked_s)
            closes[sock.close()] += 1
            retry = Socket(port, created["token"])
            again[retry.wait_closed(time.monotonic() + 5.0)] += 1
            retry.close()
            out["sent"] += 1
    out["close_latency_s"] = latencies
    out["closes"] = dict(closes)
    out["revoked_token_again"] = dict(again)


def client_main(kind: str, port: int, token: str, seconds: float) -> dict[str, Any]:
    out: dict[str, Any] = {"kind": kind, "sent": 0, "start_s": time.monotonic(), "closes": {}}
    deadline_s = out["deadline_s"] = out["start_s"] + seconds  # the attack stops; closing may take longer
    match kind:
        case "operator":
            stream_honest(port, token, deadline_s, out)
        case "frames" | "flood" | "oversize":
            stream_hostile(kind, port, token, deadline_s, out)
        case "rest":
            send_rest(port, deadline_s, out)
        case "revoke":
            revoke_sessions(port, deadline_s, out)
    out["end_s"] = time.monotonic()
    return out


# ----------------------------------------------------------------------------- the server side


class Ticks:
    """The app's metrics observer, keeping each tick's stats and its monotonic end time."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.stats: list[Any] = []
        self.at_s: list[float] = []

    def on_tick(self, stats: Any) -> None:
        self.inner.on_tick(stats)
        self.stats.append(stats)
        self.at_s.append(time.monotonic())

    def window(self, start_s: float, end_s: float) -> list[Any]:
        return [s for s, t in zip(self.stats, self.at_s, strict=False) if start_s <= t < end_s]


def rejected_frames(http: Any) -> float:
    """Sum of ``blendagger_operator_frames_rejected_total`` over reasons, from /metrics."""
    lines = http.get("/metrics").text.splitlines()
    name = "blendagger_operator_frames_rejected_total"
    return sum(float(line.split()[-1]) for line in lines if line.startswith(name + "{"))


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _spawn(kind: str, port: int, token: str, seconds: float, input_hz: float) -> subprocess.Popen[str]:
    command = [sys.executable, __file__, "--client", kind, "--port", str(port), f"--token={token}"]
    env = dict(os.environ, INPUT_HZ=str(input_hz))
    return subprocess.Popen([*command, "--seconds", str(seconds)], stdout=subprocess.PIPE, text=True, env=env)


def _result(process: subprocess.Popen[str]) -> dict[str, Any]:
    stdout, _ = process.communicate(timeout=120)
    lines = [line for line in stdout.splitlines() if line.startswith("{")]
    if process.returncode != 0 or not lines:
        raise SystemExit(f"an attack client failed ({process.returncode}): {stdout[-2000:]}")
    result: dict[str, Any] = json.loads(lines[-1])
    return result


def make_station(adapter_name: str, root: Path, observer: Any, rt_priority: int | None) -> Any:
    from robot_adapters.reference_policies import FakeReachExpert
    from server.station.settings import BrokerConfig, LoopConfig, StationConfig
    from server.station.station import Station

    match adapter_name:
        case "fake":
            from robot_adapters.fake import FakeAdapter

            adapter: Any = FakeAdapter()
            policy: Any = FakeReachExpert(adapter)
        case "mujoco":
            from robot_adapters.expert_registry import make_expert
            from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig

            adapter = MujocoAdapter(MujocoConfig(task="lift", horizon_steps=1_000_000))
            adapter.connect()
            policy = make_expert(adapter)
        case _:
            raise SystemExit(f"unknown adapter {adapter_name!r}; valid: fake, mujoco")
    # The scripted experts answer one action in microseconds: infer inline on the loop's thread.
    broker = BrokerConfig(synchronous=True, replan_every=1)
    loop = LoopConfig(realtime_priority=rt_priority)
    config = StationConfig(recorder_dir=root / "episodes", broker=broker, loop=loop)
    return Station(config, adapter, policy, observer=observer)


def _ms(values: list[float], q: float) -> str:
    return f"{np.percentile(np.asarray(values) * 1000.0, q):.2f}" if values else "-"


LOOP_HEADER = (
    "| window | ticks | lateness p50 ms | p99 ms | max ms | late > T/2 | overruns "
    "| input->command p50 ms | p99 ms | honest input applied |\n" + "| --- " * 10 + "|"
)


def loop_row(name: str, stats: list[Any], present: npt.NDArray[np.bool_], period_s: float) -> str:
    """One window's loop figures; ``present``: human_present of the episode ticks in the window."""
    lateness = [max(0.0, s.lateness_s) for s in stats]
    late = sum(1 for x in lateness if x > period_s / 2)
    inputs = [s.input_to_command_s for s in stats if s.input_to_command_s is not None]
    applied = f"{100.0 * present.mean():.1f} %" if present.size else "-"
    worst = max(lateness, default=0.0) * 1000.0
    overruns = sum(s.overrun for s in stats)
    return (
        f"| {name} | {len(stats)} | {_ms(lateness, 50)} | {_ms(lateness, 99)} | {worst:.2f} | {late} "
        f"| {overruns} | {_ms(inputs, 50)} | {_ms(inputs, 99)} | {applied} |"
    )


def merge_by_kind(results: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """One result per class: counts of several clients of a class added up."""
    merged: dict[str, dict[str, Any]] = {}
    for result in results:
        into = merged.setdefault(result["kind"], {**result, "sent": 0, "closes": {}, "clients": 0})
        into["sent"] += result["sent"]
        into["clients"] += 1
        for code, n in result["closes"].items():
            into["closes"][code] = into["closes"].get(code, 0) + n
    return merged


def class_rows(by_kind: dict[str, dict[str, Any]], window_s: float, refused_per_s: float) -> list[str]:
    rows = ["| attack class | sustained | what the service did |", "| --- | --- | --- |"]
    if r := by_kind.get("frames"):
        rows.append(
            f"| malformed operator frames ({r['clients']} sockets) | {r['sent'] / window_s:.0f} frames/s "
            "handled | typed errors "
            f"(/metrics, all classes: {refused_per_s:.0f} refused frames/s); closes {r['closes']} |"
        )
    if r := by_kind.get("flood"):
        rows.append(
            f"| frame flood, open loop | {r['sent'] / window_s:.0f} frames/s offered (socket buffers "
            f"included) | paced to the frame budget, socket kept: closes {r['closes']} |"
        )
    if r := by_kind.get("rest"):
        n_5xx = sum(v for k, v in r["statuses"].items() if int(k) >= 500)
        rows.append(
            f"| malformed REST requests | {r['sent'] / window_s:.0f} requests/s | statuses {r['statuses']}; "
            f"5xx: {n_5xx} {r['server_errors'] or ''} |"
        )
    if r := by_kind.get("revoke"):
        lat = r["close_latency_s"]
        rows.append(
            f"| revoked sessions | {r['sent'] / window_s:.1f} revocations/s | revoke -> close p50 "
            f"{_ms(lat, 50)} ms, p99 {_ms(lat, 99)} ms, max {max(lat, default=0.0) * 1000:.1f} ms; "
            f"closes {r['closes']}; the revoked token again: {r['revoked_token_again']} |"
        )
    if r := by_kind.get("oversize"):
        rows.append(
            f"| oversize frames | {r['sent'] / window_s:.0f} frames/s handled | 8 kB: typed error, socket "
            f"kept; 200 kB (every 20th batch): closes {r['closes']} |"
        )
    return rows


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--adapter", choices=("fake", "mujoco"), default="fake")
    parser.add_argument("--seconds", type=float, default=30.0, help="attack duration")
    parser.add_argument("--baseline-seconds", type=float, default=10.0)
    parser.add_argument("--classes", default=",".join(CLASSES), help="comma-separated: " + ", ".join(CLASSES))
    parser.add_argument("--input-hz", type=float, default=60.0, help="the honest operator's input rate")
    parser.add_argument(
        "--frame-sockets", type=int, default=1, help="hostile-frame clients (one socket each)"
    )
    parser.add_argument(
        "--rt-priority", type=int, default=None, help="SCHED_FIFO priority of the loop thread (up uses 20)"
    )
    parser.add_argument("--client", choices=("operator", *CLASSES), help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--token", default="", help=argparse.SUPPRESS)
    return parser.parse_args()


def main() -> int:
    args = parse_args()
    if args.client is not None:
        print(json.dumps(client_main(args.client, args.port, args.token, args.seconds)), flush=True)
        return 0
    classes = [c for c in args.classes.split(",") if c]
    if unknown := set(classes) - set(CLASSES):
        raise SystemExit(f"unknown attack classes {sorted(unknown)}; valid: {', '.join(CLASSES)}")
    os.environ.setdefault("MUJOCO_GL", "egl")

    import httpx
    import uvicorn

    from server.cli.commands import WS_MAX_BYTES
    from server.core.episode_reader import read_episode
    from server.lab.app import create_app
    from server.station.settings import ServerSettings

    root = Path(tempfile.mkdtemp(prefix="bench-attack-"))
    port = _free_port()
    holder: list[Ticks] = []

    def factory(observer: Any) -> Any:
        holder.append(Ticks(observer))
        return make_station(args.adapter, root, holder[0], args.rt_priority)

    sys.setswitchinterval(0.001)  # as blendagger serve does
    settings = ServerSettings(port=port, var_dir=root, staff_token=STAFF_TOKEN, scene_view=False)
    app = create_app(settings, factory)
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", ws_max_size=WS_MAX_BYTES)
    server = uvicorn.Server(config)
    threading.Thread(target=server.run, daemon=True).start()
    attackers: list[subprocess.Popen[str]] = []
    try:
        while getattr(app.state, "station", None) is None or not server.started:
            time.sleep(0.05)
        station, ticks = app.state.station, holder[0]
        staff = {"authorization": f"Bearer {STAFF_TOKEN}"}
        http = httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=staff, timeout=30.0)
        created = app.state.auth.create_operator_session(
            station.config.station_id, ttl_s=3600, label="honest"
        )
        honest = _spawn(
            "operator", port, created.token, args.baseline_seconds + args.seconds + 8.0, args.input_hz
        )
        while station.sessions.controller_id() is None:
            if honest.poll() is not None:
                raise SystemExit(
                    f"the honest operator exited ({honest.returncode}) before it claimed the lease"
                )
            time.sleep(0.05)
        http.post("/api/station/episode/start", json={"episode_id": "attack"}).raise_for_status()
        time.sleep(2.0)
        baseline = (time.monotonic(), time.monotonic() + args.baseline_seconds)
        time.sleep(args.baseline_seconds)
        refused_before = rejected_frames(http)
        kinds = [k for c in classes for k in [c] * (args.frame_sockets if c == "frames" else 1)]
        attackers = [_spawn(kind, port, created.token, args.seconds, args.input_hz) for kind in kinds]
        results = [_result(process) for process in attackers]
        refused_after = rejected_frames(http)
        attack = (max(r["start_s"] for r in results), min(r["deadline_s"] for r in results))
        stopped = http.post("/api/station/episode/stop", json={})
        honest_result = _result(honest)
        health = http.get("/healthz")
        station.sync_recorder()
        columns = read_episode(station.recorder.path_for("attack")).columns
    finally:
        for process in attackers:
            if process.poll() is None:
                process.kill()
        server.should_exit = True
        time.sleep(1.0)

    window_s = attack[1] - attack[0]
    print(
        f"adapter {args.adapter}; attack {window_s:.1f} s ({', '.join(classes)}); "
        f"baseline {baseline[1] - baseline[0]:.0f} s; loop SCHED_FIFO priority {args.rt_priority}\n"
    )
    print(LOOP_HEADER)
    t, present = columns["t_monotonic_s"], columns["human_present"]
    for name, (start_s, end_s) in (("baseline", baseline), ("attack", attack)):
        in_window = (t >= start_s) & (t < end_s)
        print(loop_row(name, ticks.window(start_s, end_s), present[in_window], station.config.loop.period_s))
    print()
    refused_per_s = (refused_after - refused_before) / window_s
    print("\n".join(class_rows(merge_by_kind(results), window_s, refused_per_s)))
    abnormal = sum(r["closes"].get(str(ABNORMAL_CLOSURE), 0) for r in [*results, honest_result])
    print(f"\nsockets closed without a close frame (1006): {abnormal}")
    print(f"honest operator: {honest_result['sent']} inputs sent; closes {honest_result['closes']}")
    print(
        f"episode stop: HTTP {stopped.status_code}; /healthz after: {health.status_code} {health.text[:120]}"
    )
    shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
