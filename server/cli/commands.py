"""Server subcommands: ``blendagger up`` (everything, one command) and ``blendagger serve``.

``up`` on first run records scripted demonstrations of the default task with
``robot_adapters.demos.record_demos``, trains a ``cpu-small`` policy from them in a subprocess
(``blendagger train``; a few minutes on a laptop CPU), and caches both under ``--var-dir``
(``var/demos/<task>``, ``var/checkpoints/default-<task>-cpu-small``). Then it starts the policy
worker as a separate process (``blendagger worker``: torch stays out of the server's process and
its GIL) and serves the station with the MuJoCo adapter, printing the URL, the staff token and
an operator link. The control-loop thread asks for SCHED_FIFO priority
(``--rt-priority``, default 20; refused rights only log a warning) so other processes on the
machine cannot delay its deadlines. ``serve`` is the server alone (adapter ``fake`` or
``mujoco``, a worker URL). FastAPI, uvicorn and the adapters are imported inside the handlers.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Final
from urllib.parse import urlparse

log = logging.getLogger("blendagger")

DEFAULT_TASK = "lift"
DEFAULT_DEMOS = 20
WS_MAX_BYTES = 64 * 1024  # the websocket layer cuts anything far above an operator frame


def register(sub: Any) -> None:
    up = sub.add_parser("up", help="start the policy worker, the server and the MuJoCo simulation")
    _common(up)
    up.add_argument("--task", default=DEFAULT_TASK, help="task of the default policy (default: lift)")
    up.add_argument("--demos", type=int, default=DEFAULT_DEMOS, help="scripted demos for the default policy")
    up.add_argument(
        "--checkpoint", type=Path, default=None, help="serve this checkpoint instead of the default"
    )
    up.add_argument("--worker-port", type=int, default=8765)
    up.add_argument("--train-steps", type=int, default=None, help="override the preset's training steps")
    up.set_defaults(handler=_up)

    serve = sub.add_parser("serve", help="start the teleoperation server alone (needs a running worker)")
    _common(serve)
    serve.add_argument("--adapter", choices=("fake", "mujoco"), default="mujoco")
    serve.add_argument("--task", default=DEFAULT_TASK)
    serve.add_argument("--worker-url", default="ws://127.0.0.1:8765")
    serve.set_defaults(handler=_serve)


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8080)
    parser.add_argument("--var-dir", type=Path, default=Path("var"))
    parser.add_argument("--mode", default="blendagger", help="arbitration mode at start")
    parser.add_argument("--station-id", default="station-1")
    parser.add_argument(
        "--scene-view",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="serve the 3D view (viser) next to the page",
    )
    parser.add_argument("--scene-view-port", type=int, default=8081)
    parser.add_argument("--worker-api-key", default=os.environ.get("BLENDAGGER_WORKER_API_KEY"))
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=20,
        help="SCHED_FIFO priority of the control-loop thread (Linux; 0: normal scheduling). "
        "Without the right to use it the loop runs normally and a warning is logged.",
    )


# ------------------------------------------------------------------------------- up


def _up(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    var_dir: Path = args.var_dir
    checkpoint = args.checkpoint or ensure_default_checkpoint(
        var_dir, args.task, args.demos, args.train_steps
    )
    worker_url = f"ws://127.0.0.1:{args.worker_port}"
    worker = start_worker(checkpoint, args.worker_port, args.worker_api_key, var_dir)
    try:
        wait_for_port("127.0.0.1", args.worker_port, timeout_s=120.0, process=worker)
        log.info("policy worker ready at %s (checkpoint %s)", worker_url, checkpoint)
        return _run_server(args, adapter_name="mujoco", worker_url=worker_url)
    finally:
        worker.terminate()
        try:
            worker.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            worker.kill()


def _blendagger() -> list[str]:
    exe = shutil.which("blendagger")
    return [exe] if exe else [sys.executable, "-m", "server.cli.main"]


def ensure_default_checkpoint(var_dir: Path, task: str, n_demos: int, train_steps: int | None) -> Path:
    """The cached default checkpoint; records demos and trains it on first run."""
    out = var_dir / "checkpoints" / f"default-{task}-cpu-small"
    done = out / ".complete"
    if done.exists():
        return Path(done.read_text(encoding="utf-8").strip())
    demos = var_dir / "demos" / task
    have = len(list(demos.glob("*.episode"))) if demos.exists() else 0
    if have < n_demos:
        log.info("recording %d scripted %s demonstrations into %s (first run)", n_demos, task, demos)
        if demos.exists():  # an earlier first run was cut short: keep its files, start afresh
            demos.rename(demos.with_name(f"{demos.name}-partial-{time.strftime('%Y%m%d-%H%M%S')}"))
        try:
            from robot_adapters.demos import record_demos
        except ModuleNotFoundError:
            record_demos_with_station(task, n_demos, demos, seed=0)
        else:
            record_demos(task, n_demos, demos, seed=0)
    log.info("training the default cpu-small policy into %s (first run, a few minutes)", out)
    command = [
        *_blendagger(),
        "train",
        "--data",
        str(demos),
        "--out",
        str(out),
        "--preset",
        "cpu-small",
        "--threads",
        str(max(1, (os.cpu_count() or 2) - 1)),
        "--no-progress",
    ]
    if train_steps is not None:
        command += ["--steps", str(train_steps)]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise SystemExit(f"training failed ({result.returncode}):\n{result.stderr[-4000:]}")
    checkpoint = out
    for line in result.stdout.splitlines():
        if line.startswith("checkpoint:"):
            checkpoint = Path(line.split(":", 1)[1].strip())
    done.write_text(str(checkpoint), encoding="utf-8")
    return checkpoint


def record_demos_with_station(task: str, n_demos: int, out_dir: Path, seed: int = 0) -> list[Path]:
    """Scripted-expert demos through the station's non-real-time loop (MuJoCo adapter).

    Used by ``up`` when ``robot_adapters.demos`` is not installed; only successful episodes are
    moved into ``out_dir``; failed ones stay in ``<out_dir>-attempts`` (recorded data is kept).
    """
    from robot_adapters.expert_registry import make_expert
    from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
    from server.core.episode_format import EpisodeSource
    from server.station.settings import BrokerConfig, LoopConfig, StationConfig
    from server.station.station import Station

    adapter = MujocoAdapter(MujocoConfig(task=task))
    adapter.connect()
    config = StationConfig(
        loop=LoopConfig(realtime=False),
        broker=BrokerConfig(synchronous=True, replan_every=1),
        recorder_dir=out_dir.parent / f"{out_dir.name}-attempts",  # not under out_dir: rglob
        mode="autonomous",
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    kept: list[Path] = []
    stamp = time.strftime("%Y%m%d%H%M%S")
    with Station(config, adapter, make_expert(adapter)) as station:
        attempt = 0
        while len(kept) < n_demos and attempt < 3 * n_demos:
            episode_id = f"demo-{task}-{stamp}-{seed + attempt:04d}"
            summary = station.run_episode(
                episode_id=episode_id,
                task=task,
                seed=seed + attempt,
                source=EpisodeSource.DEMO,
                metadata={"expert": "scripted"},
                max_ticks=1200,
            )
            attempt += 1
            if summary.success:
                station.sync_recorder()
                target = out_dir / Path(summary.path).name
                Path(summary.path).rename(target)
                kept.append(target)
    if len(kept) < n_demos:
        raise SystemExit(f"the scripted expert succeeded in only {len(kept)} of {attempt} {task} episodes")
    return kept


WORKER_NICENESS: Final = 5


def start_worker(checkpoint: Path, port: int, api_key: str | None, var_dir: Path) -> subprocess.Popen[bytes]:
    """``blendagger worker`` as a child process; its log goes to ``var/worker.log``.

    The worker shares this machine's CPUs with the control loop, so it runs at nice 5: under
    contention the server's threads (the loop, and the recorder and websocket threads whose GIL
    the loop may wait for) win a core over inference. A cheap default, not a measured cure: on
    the 2-vCPU development container nice 0 vs 5 made no consistent difference to the loop's
    rare late ticks, which came from the platform (docs/results/benchmarks.md).
    """
    var_dir.mkdir(parents=True, exist_ok=True)
    command = [*_blendagger(), "worker", "--checkpoint", str(checkpoint), "--port", str(port)]
    command += ["--nice", str(WORKER_NICENESS)]
    env = dict(os.environ)
    if api_key:
        env["BLENDAGGER_WORKER_API_KEY"] = api_key
    logfile = open(var_dir / "worker.log", "ab")  # noqa: SIM115 - inherited by the child
    return subprocess.Popen(command, stdout=logfile, stderr=subprocess.STDOUT, env=env)


def wait_for_port(
    host: str, port: int, timeout_s: float, process: subprocess.Popen[bytes] | None = None
) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process is not None and process.poll() is not None:
            raise SystemExit(f"the policy worker exited with code {process.returncode}; see var/worker.log")
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.2)
    raise SystemExit(f"nothing listens on {host}:{port} after {timeout_s:.0f} s")


# ------------------------------------------------------------------------------- serve


def _serve(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    url = urlparse(args.worker_url)
    wait_for_port(url.hostname or "127.0.0.1", url.port or 8765, timeout_s=60.0)
    return _run_server(args, adapter_name=args.adapter, worker_url=args.worker_url)


def make_adapter(name: str, task: str) -> Any:
    match name:
        case "fake":
            from robot_adapters.fake import FakeAdapter

            return FakeAdapter()
        case "mujoco":
            from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig

            return MujocoAdapter(MujocoConfig(task=task))
    raise SystemExit(f"unknown adapter {name!r}; valid: fake, mujoco")


def _run_server(args: argparse.Namespace, adapter_name: str, worker_url: str) -> int:
    import uvicorn

    from policy_worker.client import RemotePolicy
    from server.lab.app import create_app
    from server.lab.auth import load_or_create_staff_token
    from server.station.loop_types import TickObserver
    from server.station.settings import LoopConfig, OperatorConfig, ServerSettings, StationConfig
    from server.station.station import Station

    # The loop thread shares the GIL with the HTTP threads: ask for it back within 1 ms.
    sys.setswitchinterval(0.001)
    var_dir: Path = args.var_dir
    staff_token = load_or_create_staff_token(var_dir)
    settings = ServerSettings(
        host=args.host,
        port=args.port,
        var_dir=var_dir,
        staff_token=staff_token,
        scene_view=args.scene_view,
        scene_view_port=args.scene_view_port,
    )

    def factory(observer: TickObserver) -> Station:
        policy = RemotePolicy(worker_url, api_key=args.worker_api_key, timeout_s=2.0)
        config = StationConfig(
            station_id=args.station_id,
            mode=args.mode,
            recorder_dir=var_dir / "episodes",
            operator=OperatorConfig(default_task=args.task),
            loop=LoopConfig(realtime_priority=args.rt_priority or None),
        )
        return Station(config, make_adapter(adapter_name, args.task), policy, observer=observer)

    app = create_app(settings, factory, worker_url=worker_url)
    server = uvicorn.Server(
        uvicorn.Config(app, host=args.host, port=args.port, ws_max_size=WS_MAX_BYTES, log_level="warning")
    )
    threading.Thread(target=_announce, args=(app, settings, args.station_id), daemon=True).start()
    with contextlib.suppress(KeyboardInterrupt):
        server.run()
    return 0


def _announce(app: Any, settings: Any, station_id: str) -> None:
    """Once the station runs: print the URL, the staff token and an operator link."""
    deadline = time.monotonic() + 300.0
    while time.monotonic() < deadline and not getattr(app.state, "ready", False):
        time.sleep(0.2)
    base = f"http://{settings.host}:{settings.port}"
    lines = [f"blendagger is up: {base}/", f"  staff token:    {settings.staff_token}"]
    auth = getattr(app.state, "auth", None)
    if auth is not None and hasattr(auth, "create_operator_session"):
        session = auth.create_operator_session(station_id, ttl_s=24 * 3600.0, label="local operator")
        lines.append(f"  operator link:  {base}{session.link}  (valid 24 h)")
    view = getattr(app.state, "scene_view", None)
    if view is not None:
        lines.append(f"  3D view:        {view.url}")
    lines.append("  metrics:        " + base + "/metrics   API docs: " + base + "/docs")
    print("\n".join(lines), flush=True)
