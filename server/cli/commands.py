"""Server subcommands: ``blendagger up`` (everything, one command) and ``blendagger serve``.

Both take one station (``server.cli.station_setup.StationSetup``) from a station file
(``--station FILE``, see ``examples/stations/``) and flags, or the built-in default (MuJoCo
Lift); refusals are one line naming the file and key, before anything starts. ``up`` on first
run records scripted demonstrations of the task with ``robot_adapters.demos.record_demos``,
trains a ``cpu-small`` policy from them in a subprocess (``blendagger train``; a few minutes on
a laptop CPU), and caches both under the var dir (``var/demos/<task>``,
``var/checkpoints/default-<task>-cpu-small``). Then it starts the policy worker as a separate
process (``blendagger worker``: torch stays out of the server's process and its GIL) and serves
the station, printing the URL, the staff token and an operator link. The default station's
control-loop thread asks for SCHED_FIFO priority 20 (``--loop.realtime-priority``; refused
rights only log a warning). ``serve`` is the server alone. FastAPI, uvicorn and the adapters
are imported inside the handlers.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from server.cli.ports import ports_problem
from server.cli.process_group import exit_on_signals
from server.cli.serve_args import ServeCommand, UpCommand, parse_station_command
from server.cli.station_file import StationFileError
from server.cli.station_setup import StationSetup, StationSetupError
from server.cli.worker_supervisor import WORKER_NICENESS as WORKER_NICENESS  # noqa: PLC0414 - re-export
from server.cli.worker_supervisor import (
    WorkerSupervisor,
    WorkerSupervisorConfig,
    WorkerSupervisorError,
    load_or_create_worker_api_key,
    spawn_worker,
)
from server.core.episode_metadata import EXPERT
from server.core.worker_auth import WORKER_API_KEY_ENV

log = logging.getLogger("blendagger")

WS_MAX_BYTES = 64 * 1024  # the websocket layer cuts anything far above an operator frame


def up_main(argv: Sequence[str]) -> int:
    try:
        command = parse_station_command(UpCommand, argv, "blendagger up")
    except StationFileError as exc:
        print(exc, file=sys.stderr)
        return 2
    return _up(command)


def serve_main(argv: Sequence[str]) -> int:
    try:
        command = parse_station_command(ServeCommand, argv, "blendagger serve")
    except StationFileError as exc:
        print(exc, file=sys.stderr)
        return 2
    return _serve(command)


# ------------------------------------------------------------------------------- up


def _up(command: UpCommand) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    setup = command.setup
    var_dir: Path = setup.server.var_dir
    listeners = {"port": setup.server.port, "scene_view_port": setup.server.scene_view_port}
    if setup.policy == "worker":
        listeners["worker_port"] = command.worker_port  # the worker binds 127.0.0.1
    problem = ports_problem(setup.server.host, listeners, movable=("scene_view_port",))
    if problem is None and setup.policy == "worker" and setup.server.host != "127.0.0.1":
        problem = ports_problem("127.0.0.1", {"worker_port": command.worker_port})
    if problem is not None:
        print(f"blendagger up: {problem}", file=sys.stderr)
        return 2
    if setup.policy != "worker":
        return _run_server(setup, api_key=None)
    if command.checkpoint is None and setup.adapter != "mujoco":
        print(
            "blendagger up: adapter: the default policy is trained in the MuJoCo simulation; "
            f"for adapter {setup.adapter!r} give --checkpoint or policy = 'scripted'",
            file=sys.stderr,
        )
        return 2
    try:
        api_key = setup.worker.api_key() or load_or_create_worker_api_key(var_dir)
    except StationSetupError as exc:
        print(f"blendagger up: {exc}", file=sys.stderr)
        return 2
    task = setup.mujoco.task
    with exit_on_signals():  # SIGTERM/SIGHUP run the clean-up below; kill -9: the worker's pdeathsig
        checkpoint = command.checkpoint or ensure_default_checkpoint(
            var_dir, task, command.demos, command.train_steps
        )
        os.environ[WORKER_API_KEY_ENV] = api_key  # the lab's hot-loader and its jobs take it from here
        worker = WorkerSupervisor(
            WorkerSupervisorConfig.for_up(
                checkpoint, command.worker_port, api_key, var_dir, setup.server.checkpoint_roots
            )
        )
        try:
            worker.start()
        except WorkerSupervisorError as exc:
            print(f"blendagger up: {exc}", file=sys.stderr)
            return 1
        try:
            return _run_server(setup, api_key=api_key)
        finally:
            worker.stop()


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
        "--data-dirs",
        str(demos),
        "--output-dir",
        str(out),
        "--preset",
        "cpu-small",
        "--torch-threads",
        str(max(1, (os.cpu_count() or 2) - 1)),
        "--no-progress",
    ]
    if train_steps is not None:
        command += ["--num-steps", str(train_steps)]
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
                metadata={EXPERT: "scripted"},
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


def start_worker(checkpoint: Path, port: int, api_key: str | None, var_dir: Path) -> subprocess.Popen[bytes]:
    """``blendagger worker`` as a child in its own process group; its log goes to ``var/worker.log``.

    The key goes in the child's environment, never on its command line. ``up`` does not call
    this: it supervises the worker (``server.cli.worker_supervisor``: checks, restarts, ends it).
    The worker shares this machine's CPUs with the control loop, so it runs at nice
    ``WORKER_NICENESS`` (5): under contention the server's threads (the loop, and the recorder and
    websocket threads whose GIL the loop may wait for) win a core over inference. A cheap default,
    not a measured cure: on the 2-vCPU development container nice 0 vs 5 made no consistent
    difference to the loop's rare late ticks, which came from the platform
    (docs/results/benchmarks.md).
    """
    config = WorkerSupervisorConfig(
        checkpoint, port, api_key=api_key, log_path=var_dir / "worker.log", niceness=WORKER_NICENESS
    )
    return spawn_worker(config)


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


def _serve(command: ServeCommand) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    setup = command.setup
    try:
        api_key = setup.worker.api_key() if setup.policy == "worker" else None
    except StationSetupError as exc:
        print(f"blendagger serve: {exc}", file=sys.stderr)
        return 2
    listeners = {"port": setup.server.port, "scene_view_port": setup.server.scene_view_port}
    problem = ports_problem(setup.server.host, listeners, movable=("scene_view_port",))
    if problem is not None:
        print(f"blendagger serve: {problem}", file=sys.stderr)
        return 2
    if setup.policy == "worker" and setup.worker.url is not None:
        url = urlparse(setup.worker.url)
        wait_for_port(url.hostname or "127.0.0.1", url.port or 8765, timeout_s=60.0)
    return _run_server(setup, api_key=api_key)


def _run_server(setup: StationSetup, api_key: str | None) -> int:
    import uvicorn

    from server.cli.station_build import build_adapter, build_cameras, build_policy
    from server.lab.app import create_app
    from server.lab.auth import load_or_create_staff_token
    from server.station.loop_types import TickObserver
    from server.station.station import Station

    # The loop thread shares the GIL with the HTTP threads: ask for it back within 1 ms.
    sys.setswitchinterval(0.001)
    settings = setup.server
    if not settings.staff_token:
        settings = dataclasses.replace(settings, staff_token=load_or_create_staff_token(settings.var_dir))

    def factory(observer: TickObserver) -> Station:
        adapter = build_adapter(setup)
        policy = build_policy(setup, adapter, api_key)
        cameras = build_cameras(setup, adapter)
        return Station(setup.station, adapter, policy, observer=observer, cameras=cameras)

    remote = setup.policy == "worker"
    app = create_app(
        settings,
        factory,
        worker_url=setup.worker.url if remote else None,
        worker_api_key=api_key if remote else None,
    )
    server = uvicorn.Server(
        uvicorn.Config(
            app, host=settings.host, port=settings.port, ws_max_size=WS_MAX_BYTES, log_level="warning"
        )
    )
    station_id = setup.station.station_id
    threading.Thread(target=_announce, args=(app, settings, station_id), daemon=True).start()
    with contextlib.suppress(KeyboardInterrupt):
        server.run()
    return 0


def _token_is_local(settings: Any) -> bool:
    """Whether the staff token is the one kept in ``<var_dir>/staff_token`` (a local run: printing
    it is how the person who started the server gets it), rather than one a deployment supplied
    (``BLENDAGGER_STAFF_TOKEN[_FILE]``, a station file), which must never reach the logs."""
    from server.lab.auth import STAFF_TOKEN_FILE

    path = Path(settings.var_dir) / STAFF_TOKEN_FILE
    try:
        return bool(path.read_text(encoding="utf-8").strip() == settings.staff_token)
    except OSError:
        return False


def _announce(app: Any, settings: Any, station_id: str) -> None:
    """Once the station runs: print the URL, the staff token and an operator link."""
    deadline = time.monotonic() + 300.0
    while time.monotonic() < deadline and not getattr(app.state, "ready", False):
        time.sleep(0.2)
    base = f"http://{settings.host}:{settings.port}"
    local = _token_is_local(settings)
    shown = settings.staff_token if local else "(supplied by the environment or a secret file; not echoed)"
    lines = [f"blendagger is up: {base}/", f"  staff token:    {shown}"]
    auth = getattr(app.state, "auth", None)
    if not local:  # a deployment's logs are read by more people than its staff
        lines.append(f"  operator links: POST {base}/api/sessions with the staff token")
    elif auth is not None and hasattr(auth, "create_operator_session"):
        session = auth.create_operator_session(station_id, ttl_s=24 * 3600.0, label="local operator")
        lines.append(f"  operator link:  {base}{session.link}  (valid 24 h)")
    view = getattr(app.state, "scene_view", None)
    if view is not None:
        lines.append(f"  3D view:        {view.url}")
    lines.append("  metrics:        " + base + "/metrics   API docs: " + base + "/docs")
    print("\n".join(lines), flush=True)
