"""One station as one frozen dataclass: the schema of a station file and of ``serve``/``up``'s flags.

:class:`StationSetup` nests the existing configs (``StationConfig`` with its loop, broker,
operator and arbitration; ``ServerSettings``; the adapters' configs) and adds what only a
composition root knows: which adapter, where the policy comes from, how to reach the worker.
``StationConfig`` and ``ServerSettings`` are flattened (their fields are top-level keys of the
file and un-prefixed flags: ``mode``, ``loop.control_rate_hz``, ``port``); every other nested
config keeps its name as prefix (``worker.url``, ``mujoco.task``). Each default is written once,
in its dataclass; :data:`DEFAULT_STATION` is the station ``serve`` and ``up`` run without a
file (MuJoCo Lift, worker on ws://127.0.0.1:8765). :func:`checked` applies the ``task``
shorthand and refuses combinations no single dataclass can see (a worker policy without a URL,
a loop rate the adapter does not run at) with a :class:`StationSetupError` naming the key.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Final, Literal
from urllib.parse import urlparse

import tyro

from policy_worker.openpi_compat import OpenPiLink
from robot_adapters.fake import FakeConfig
from robot_adapters.mujoco_sim import MujocoConfig
from robot_adapters.xarm import XArmConfig
from server.cli.station_cameras import CameraSetup, camera_problem
from server.core.worker_auth import WORKER_API_KEY_ENV
from server.station.settings import LoopConfig, ServerSettings, StationConfig

AdapterName = Literal["mujoco", "fake", "xarm", "xarm_fake"]
PolicySource = Literal["worker", "scripted"]
WorkerProtocol = Literal["blendagger", "openpi"]
# Adapters with a scripted policy: fake and mujoco a scripted expert; the xArm holds still
# (robot_adapters.hold_still_policy: teleoperation before any policy is trained).
SCRIPTED_ADAPTERS: Final = ("fake", "mujoco", "xarm", "xarm_fake")
# Nested configs whose fields are top-level keys (file) and un-prefixed flags (command line).
FLATTENED_FIELDS: Final = frozenset({"station", "server"})
_FLAT = tyro.conf.arg(name="")


class StationSetupError(ValueError):
    """A station setup that cannot start: ``key`` is the dotted key, ``reason`` says why."""

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(f"{key}: {reason}" if key else reason)
        self.key = key
        self.reason = reason


@dataclass(frozen=True)
class WorkerLink:
    """How the station reaches its policy worker (``blendagger worker``, websocket + msgpack)."""

    url: str | None = None
    """the worker's websocket URL, e.g. ws://127.0.0.1:8765 (needed when policy is worker; up uses its own)"""
    api_key_env: str = WORKER_API_KEY_ENV
    """environment variable holding the worker's API key (unset or empty: no key)"""
    api_key_file: Path | None = None
    """file whose first line is the worker's API key; wins over api_key_env (a key never goes inline)"""
    timeout_s: float = 2.0
    """longest wait for one reply of the worker [s]"""
    protocol: WorkerProtocol = "blendagger"
    """blendagger: this project's worker; openpi: a server speaking openpi's protocol (docs/interop.md)"""
    confidence_knn: Path | None = None
    """protocol openpi: observation-kNN directory of C (unset: the server's C, else C = 1 and a warning)"""
    openpi: OpenPiLink = field(default_factory=OpenPiLink)
    """protocol openpi: the observation-key mapping and replanning (a [worker.openpi] table)"""

    def __post_init__(self) -> None:
        if self.url is not None and urlparse(self.url).scheme not in ("ws", "wss"):
            raise ValueError(f"url must be a ws:// or wss:// URL, got {self.url!r}")
        if not self.api_key_env.isidentifier():
            raise ValueError(f"api_key_env must name an environment variable, got {self.api_key_env!r}")
        if not self.timeout_s > 0:
            raise ValueError(f"timeout_s must be positive, got {self.timeout_s}")
        if self.confidence_knn is not None and self.protocol != "openpi":
            raise ValueError("confidence_knn is for protocol 'openpi' (a worker reports its own C)")

    def api_key(self) -> str | None:
        """The key from ``api_key_file`` or ``$api_key_env``; a named file must hold one."""
        if self.api_key_file is not None:
            try:
                lines = self.api_key_file.read_text(encoding="utf-8").splitlines()
            except OSError as exc:
                raise StationSetupError("worker.api_key_file", f"cannot be read: {exc.strerror}") from None
            key = lines[0].strip() if lines else ""
            if not key:
                raise StationSetupError("worker.api_key_file", f"{self.api_key_file} holds no key")
            return key
        return os.environ.get(self.api_key_env) or None


@dataclass(frozen=True)
class StationSetup:
    """One station: its robot adapter, its policy, the station's loop, broker, operator and
    arbitration settings, and the HTTP service (page, REST API, 3D view) around it."""

    adapter: AdapterName = "mujoco"
    """robot backend: mujoco (robosuite simulation), fake (kinematic test robot), xarm (a real
    xArm), xarm_fake (the xArm adapter on the in-process SDK fake, no hardware)"""
    policy: PolicySource = "worker"
    """worker: a policy worker at worker.url; scripted: the adapter's scripted expert, in-process
    (for xarm: hold still, so that mode = teleop runs before any policy is trained)"""
    task: str | None = None
    """shorthand for mujoco.task and operator.default_task together (and up's default policy's task)"""
    station: Annotated[StationConfig, _FLAT] = field(default_factory=StationConfig)
    """the station: arbitration mode and parameters, loop, broker, operator rules, recorder"""
    server: Annotated[ServerSettings, _FLAT] = field(default_factory=ServerSettings)
    """the HTTP service: address, var folder, 3D view"""
    worker: WorkerLink = field(default_factory=WorkerLink)
    """the policy worker (policy = worker)"""
    mujoco: MujocoConfig = field(default_factory=MujocoConfig)
    """the MuJoCo/robosuite adapter (adapter = mujoco)"""
    fake: FakeConfig = field(default_factory=FakeConfig)
    """the fake adapter (adapter = fake)"""
    xarm: Annotated[XArmConfig | None, tyro.conf.AvoidSubcommands] = None
    """the xArm adapter (adapter = xarm or xarm_fake): a station file's [xarm] table, at least ip"""
    cameras: tuple[CameraSetup, ...] = ()
    """the station's cameras: a station file's [[cameras]] tables (server.cli.station_cameras)"""

    @property
    def adapter_rate_hz(self) -> float:
        """The control rate the chosen adapter is configured for [Hz]."""
        match self.adapter:
            case "mujoco":
                return self.mujoco.control_rate_hz
            case "fake":
                return self.fake.control_rate_hz
        return self.xarm.control_rate_hz if self.xarm is not None else self.station.loop.control_rate_hz


DEFAULT_STATION: Final = StationSetup(
    station=StationConfig(loop=LoopConfig(realtime_priority=20)),
    server=ServerSettings(scene_view=True),
    worker=WorkerLink(url="ws://127.0.0.1:8765"),
)
"""``serve``/``up`` without a station file: MuJoCo Lift, a worker on the default port, SCHED_FIFO 20
for the loop thread (refused rights only log a warning), the 3D view on."""


def checked(setup: StationSetup) -> StationSetup:
    """``setup`` with the ``task`` shorthand applied, or a :class:`StationSetupError`."""
    if setup.task is not None:
        operator = dataclasses.replace(setup.station.operator, default_task=setup.task)
        setup = dataclasses.replace(
            setup,
            task=None,
            station=dataclasses.replace(setup.station, operator=operator),
            mujoco=dataclasses.replace(setup.mujoco, task=setup.task),
        )
    if setup.policy == "worker" and setup.worker.url is None:
        raise StationSetupError("worker.url", "required when policy is 'worker' (or set policy = 'scripted')")
    if setup.policy == "scripted" and setup.adapter not in SCRIPTED_ADAPTERS:
        raise StationSetupError(
            "policy",
            f"no scripted expert for adapter {setup.adapter!r}; scripted works with: "
            + ", ".join(SCRIPTED_ADAPTERS),
        )
    if setup.adapter in ("xarm", "xarm_fake") and setup.xarm is None:
        raise StationSetupError("xarm.ip", f"required for adapter {setup.adapter!r} (an [xarm] table)")
    adapter_images = [f"{c}_image" for c in setup.mujoco.cameras] if setup.adapter == "mujoco" else []
    problem = camera_problem(setup.cameras, setup.adapter, adapter_images)
    if problem is not None:
        raise StationSetupError(*problem)
    operator_task = setup.station.operator.default_task
    if setup.adapter == "mujoco" and operator_task != setup.mujoco.task:
        raise StationSetupError(
            "operator.default_task",
            f"{operator_task!r} differs from mujoco.task {setup.mujoco.task!r} (episodes would be "
            "labelled with the wrong task); set task to set both",
        )
    loop_hz = setup.station.loop.control_rate_hz
    if setup.adapter_rate_hz != loop_hz:
        raise StationSetupError(
            "loop.control_rate_hz",
            f"{loop_hz} Hz differs from {setup.adapter.removesuffix('_fake')}.control_rate_hz "
            f"{setup.adapter_rate_hz} Hz (the adapter scales commands by its rate); set both",
        )
    return setup
