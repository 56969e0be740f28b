"""``blendagger study-sim``: simulated participants take a whole study on a fresh lab, then export.

A fresh lab in ``--out`` (database, episodes) and the MuJoCo station (Lift by default) served by
uvicorn on a free loopback port. The station's policy is a real policy worker process
(``blendagger worker``, supervised as ``blendagger up`` supervises it:
``server.cli.worker_supervisor``) serving the study's checkpoints: ``--policy NAME=CHECKPOINT``
(repeated), or two trained on first use (``server.cli.study_policies``). The checkpoints are
registered with the lab (``POST /api/checkpoints``) and named in the study's design, so the
study runner hot-loads each set's policy into the worker (``server.lab.worker_loader``) as in a
real study. Each simulated participant (``server.lab.study.simulated``) takes the study through
the participant API and the operator websocket, driven by a simulated person of the operator
model (``robot_adapters.operator_model``, person ``i`` of ``--operator-group`` under ``--seed``).
A trial lasts at most the task's horizon and ends when the person sees the task done. The export
lands in ``--out/export`` (layout: docs/user-study.md).
"""

from __future__ import annotations

import logging
import secrets
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import tyro

from server.cli.dataclass_cli import parse

log = logging.getLogger("blendagger.study_sim")


@dataclass(frozen=True)
class StudySimCommand:
    """Simulated participants take a study on MuJoCo with real policies, then it is exported."""

    out: Path = Path("var/study-sim")
    """Folder of the fresh lab (database, episodes, worker log) and of the export (``OUT/export``)."""
    participants: int = 2
    """Number of simulated participants."""
    task: str = "lift"
    """MuJoCo task."""
    methods: tuple[str, ...] = ("blendagger", "hg_dagger")
    """Arbitration methods compared (the trial sets are methods x policies)."""
    policy: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """A policy as NAME=CHECKPOINT (repeat the flag; none: two cpu-small policies trained on first use)."""
    cache_dir: Path = Path("var")
    """Where demonstrations and the trained default policies are cached (as ``blendagger up``)."""
    trials_per_set: int = 1
    """Trials in each trial set."""
    teleop_practice: int = 0
    """Full-teleoperation practice trials."""
    method_practice: int = 0
    """Practice trials per method."""
    trial_s: float | None = None
    """Longest trial in seconds (None: the task's horizon at the control rate)."""
    seed: int = 0
    """Seed of the counterbalancing, the population of simulated people and their answers."""
    operator_group: str = "novice"
    """Population group of the simulated people (robot_adapters.operator_model.population)."""

    def __post_init__(self) -> None:
        if not 1 <= self.participants <= 100:
            raise ValueError("participants must be in 1..100")
        if self.trial_s is not None and not 0 < self.trial_s <= 600:
            raise ValueError("trial_s must be in (0, 600]")
        if self.seed < 0:
            raise ValueError("seed must be >= 0")


def study_sim_main(argv: Sequence[str]) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per request otherwise
    command = parse(StudySimCommand, argv, "blendagger study-sim")
    started = time.monotonic()
    export_dir = run_study_sim(command)
    print(f"study export: {export_dir} ({time.monotonic() - started:.0f} s)")
    return 0


def run_study_sim(command: StudySimCommand) -> Path:
    from server.cli.study_policies import study_policies
    from server.cli.worker_supervisor import WorkerSupervisor, WorkerSupervisorConfig

    command.out.mkdir(parents=True, exist_ok=True)
    policies = study_policies(command.policy, command.cache_dir, command.task)
    roots = tuple(dict.fromkeys(path.parent for _, path in policies))
    api_key = secrets.token_urlsafe(32)
    worker = WorkerSupervisor(
        WorkerSupervisorConfig(
            policies[0][1],
            _free_port(),
            api_key=api_key,
            checkpoint_roots=roots,
            log_path=command.out / "worker.log",
            served_checkpoint_file=command.out / "worker_served_checkpoint",
        )
    )
    worker.start()
    try:
        return _run_study(command, policies, roots, worker.url, api_key)
    finally:
        worker.stop()


def _run_study(
    command: StudySimCommand,
    policies: tuple[tuple[str, Path], ...],
    roots: tuple[Path, ...],
    worker_url: str,
    api_key: str,
) -> Path:
    import httpx
    import uvicorn

    from policy_worker.client import RemotePolicy
    from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
    from server.lab.app import create_app
    from server.lab.study.simulated import SimulatedParticipant, SimulatedParticipantConfig
    from server.station.settings import ServerSettings, StationConfig
    from server.station.station import Station

    staff_token = secrets.token_urlsafe(24)
    adapter = MujocoAdapter(MujocoConfig(task=command.task, seed=command.seed))
    stations: list[Station] = []

    def factory(observer: Any) -> Station:
        adapter.connect()
        policy = RemotePolicy(worker_url, api_key=api_key, timeout_s=5.0)
        station = Station(
            StationConfig(recorder_dir=command.out / "episodes"), adapter, policy, observer=observer
        )
        stations.append(station)
        return station

    settings = ServerSettings(
        var_dir=command.out, staff_token=staff_token, scene_view=False, checkpoint_roots=roots
    )
    app = create_app(settings, factory, worker_url=worker_url, worker_api_key=api_key)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = int(sock.getsockname()[1])
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    base_url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120.0
        while not server.started or getattr(app.state, "station", None) is None:
            if time.monotonic() > deadline or not thread.is_alive():
                raise RuntimeError("the study server did not start within 120 s")
            time.sleep(0.05)
        staff = httpx.Client(
            base_url=base_url, headers={"Authorization": f"Bearer {staff_token}"}, timeout=120.0
        )
        choices = []
        for label, path in policies:
            registered = _ok(staff.post("/api/checkpoints", json={"path": str(path), "metrics": {}}))
            choices.append({"label": label, "checkpoint_id": registered["id"]})
        rate_hz = stations[0].config.loop.control_rate_hz
        trial_s = command.trial_s or adapter.horizon_steps / rate_hz
        design = {
            "name": f"study-sim-{command.seed}",
            "task": command.task,
            "methods": list(command.methods),
            "policies": choices,
            "trials_per_set": command.trials_per_set,
            "practice": {"device_practice": False, "teleop_trials": command.teleop_practice,
                         "trials_per_method": command.method_practice},
            "seed": command.seed,
            "trial_timeout_s": trial_s + 5.0,  # the person stops at trial_s; the server's backstop
        }  # fmt: skip
        study = _ok(staff.post("/api/studies", json=design))
        for index in range(command.participants):
            created = _ok(
                staff.post(
                    f"/api/studies/{study['id']}/participants", json={"pseudonym": f"S{index + 1:02d}"}
                )
            )
            seed = command.seed * 1000 + index
            driver = _person_driver(adapter, command.operator_group, index, command.seed, rate_hz)
            config = SimulatedParticipantConfig(seed=seed, rate_hz=rate_hz, max_trial_s=trial_s)
            log.info(
                "participant %d of %d (%s) starts", index + 1, command.participants, created["pseudonym"]
            )
            SimulatedParticipant(base_url, created["token"], driver, config).run()
        exported = _ok(staff.post(f"/api/studies/{study['id']}/export"))
        staff.close()
        target = command.out / "export"
        if target.exists():
            target = command.out / f"export-{int(time.time())}"
        Path(exported["directory"]).rename(target)
        return target
    finally:
        server.should_exit = True
        thread.join(timeout=30.0)
        sock.close()


def _person_driver(adapter: Any, group: str, index: int, population_seed: int, rate_hz: float) -> Any:
    """Person ``index`` of ``group`` (operator model v2), watching the scene of ``adapter``: their
    plan reads the objects they see, and they see the task done when the adapter reports success."""
    from robot_adapters.operator_model import SimulatedPerson, make_intent, sample_person
    from server.lab.study.simulated import OperatorDriver

    person = sample_person(group, index, population_seed)
    operator = SimulatedPerson(make_intent(adapter, person.intent, rate_hz), person, rate_hz)
    return OperatorDriver(operator, task_done=lambda: bool(adapter.progress().success))


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _ok(response: Any) -> Any:
    if response.status_code >= 400:
        raise RuntimeError(
            f"{response.request.method} {response.request.url.path}: {response.status_code} {response.text}"
        )
    return response.json()
