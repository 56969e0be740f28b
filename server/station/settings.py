"""Configuration of the teleoperation server: frozen dataclasses, validated on construction.

Every duration is in seconds (``*_s``), every rate in hertz (``*_hz``). The composition roots
(``server.lab.app.create_app``, ``server.cli.commands``) build these once and pass them down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from robot_adapters.cameras import DEFAULT_STALE_PERIODS
from server.core.arbitration import MODE_FROM_NAME, ArbitrationConfig
from server.station.recorder_health import RecorderConfig


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class LoopConfig:
    """The control loop's timing.

    ``realtime=False`` steps as fast as possible (same code path, no sleeping): simulation
    experiments and deterministic tests. ``spin_s`` is how long before a deadline the loop stops
    sleeping and busy-waits. A tick that starts later than ``overrun_threshold_s`` after its
    deadline is an overrun; more than ``resync_after_s`` behind, the schedule is re-anchored
    (the missed deadlines are counted as overruns, never executed in a burst).
    """

    control_rate_hz: float = 30.0
    """Ticks per second of the loop [Hz]; must match the adapter's control rate."""
    realtime: bool = True
    """Tick on the wall clock (True) or as fast as possible on the caller's thread (False)."""
    spin_s: float = 0.001
    """Busy-wait this long before each deadline instead of sleeping [s]."""
    overrun_threshold_s: float | None = None  # default: half a period
    resync_after_s: float | None = None  # default: two periods
    snapshot_every_ticks: int = 1
    """Publish a state snapshot every N ticks."""
    realtime_priority: int | None = None  # SCHED_FIFO priority of the loop thread (Linux, needs rights)
    # Before a real-time loop starts: gc.collect() then gc.freeze(), so that the interpreter's
    # periodic full collections (which hold the GIL while they scan every tracked object: tens
    # of ms over the heap that FastAPI, robosuite and mujoco leave behind) only scan objects
    # created after start. Process-wide; the frozen heap is never collected (it is the
    # long-lived import-time heap, which would survive collections anyway).
    freeze_gc: bool = True

    def __post_init__(self) -> None:
        _positive("control_rate_hz", self.control_rate_hz)
        if self.realtime_priority is not None and not 1 <= self.realtime_priority <= 99:
            raise ValueError(f"realtime_priority must be in [1, 99], got {self.realtime_priority}")
        if not 0.0 <= self.spin_s < self.period_s:
            raise ValueError(f"spin_s must be in [0, period_s={self.period_s}), got {self.spin_s}")
        if self.overrun_threshold_s is not None:
            _positive("overrun_threshold_s", self.overrun_threshold_s)
        if self.resync_after_s is not None:
            _positive("resync_after_s", self.resync_after_s)
        if self.snapshot_every_ticks < 1:
            raise ValueError("snapshot_every_ticks must be >= 1")

    @property
    def period_s(self) -> float:
        return 1.0 / self.control_rate_hz

    @property
    def overrun_s(self) -> float:
        return self.overrun_threshold_s if self.overrun_threshold_s is not None else 0.5 * self.period_s

    @property
    def resync_s(self) -> float:
        return self.resync_after_s if self.resync_after_s is not None else 2.0 * self.period_s


@dataclass(frozen=True)
class BrokerConfig:
    """The chunk broker: when to ask the policy for the next chunk and what to do when it fails.

    ``replan_every`` actions of a chunk are executed before the next chunk takes over (T_a).
    The request is sent ``lead`` ticks early, where lead = ceil(slowest of the last
    ``latency_window`` reply latencies / period) + ``margin_ticks``. ``synchronous=True``
    (non-real-time stepping) infers inline, so a run is deterministic. A request outstanding
    longer than ``request_timeout_s`` counts as a failure; after a failure the broker waits
    ``retry_backoff_s`` (doubling up to ``max_backoff_s``). ``hold_on_failure`` drops the
    buffered chunk on a failure (the robot holds at once) instead of executing the rest of it.
    """

    replan_every: int | None = None  # default: the policy's n_action_steps
    margin_ticks: int = 1
    """Extra ticks of lead on top of the measured reply latency."""
    initial_latency_s: float = 0.05
    """Reply latency assumed before the first reply [s]."""
    latency_ema: float = 0.8  # smoothing of the reported latency
    latency_window: int = 20  # replies whose slowest latency sizes the lead
    request_timeout_s: float = 1.0
    """A request outstanding this long counts as a failure [s]."""
    retry_backoff_s: float = 0.25
    """Wait after a failure before the next request; doubles per failure [s]."""
    max_backoff_s: float = 2.0
    """Longest wait between failed requests [s]."""
    first_chunk_timeout_s: float = 10.0
    """Longest wait for the first chunk of an episode [s]."""
    synchronous: bool = False
    """Infer inline on the loop's thread (deterministic non-real-time runs)."""
    hold_on_failure: bool = True
    """On a failure drop the buffered chunk and hold at once (else finish it)."""
    heartbeat_s: float = 1.0
    """While no chunk is asked for (no episode), check the policy (``check_alive``) this often, so a
    worker that died while the station was idle shows in /healthz; 0: never [s]."""

    def __post_init__(self) -> None:
        if self.replan_every is not None and self.replan_every < 1:
            raise ValueError(f"replan_every must be >= 1, got {self.replan_every}")
        if self.latency_window < 1:
            raise ValueError("latency_window must be >= 1")
        if self.margin_ticks < 0:
            raise ValueError("margin_ticks must be >= 0")
        if not 0.0 <= self.latency_ema < 1.0:
            raise ValueError(f"latency_ema must be in [0, 1), got {self.latency_ema}")
        for name in ("initial_latency_s", "request_timeout_s", "retry_backoff_s", "max_backoff_s"):
            _positive(name, getattr(self, name))
        _positive("first_chunk_timeout_s", self.first_chunk_timeout_s)
        if not (math.isfinite(self.heartbeat_s) and self.heartbeat_s >= 0):
            raise ValueError(f"heartbeat_s must be >= 0 seconds, got {self.heartbeat_s!r}")


@dataclass(frozen=True)
class OperatorConfig:
    """Operator connections: input rate limit, deadman, snapshot rate, lease rules.

    Inputs above ``max_input_rate_hz`` (with a burst allowance of ``input_burst``) are dropped
    and answered with ``RATE_LIMITED``. If the controlling operator's latest input is older than
    ``deadman_s`` it is treated as no input (zero): the arbitration hands control back to the
    policy through its EMA, and the snapshot says so.
    """

    max_input_rate_hz: float = 120.0
    """Operator inputs accepted per second; more are answered RATE_LIMITED [Hz]."""
    input_burst: int = 12
    """Inputs accepted in a burst above the rate limit."""
    deadman_s: float = 0.2
    """An input older than this counts as no input: control returns to the policy [s]."""
    snapshot_rate_hz: float = 30.0
    """State snapshots sent to each operator per second [Hz]."""
    operators_may_run_episodes: bool = True
    """Operators (not only staff) may start and stop episodes."""
    default_task: str = "lift"
    """Task name recorded for episodes the operator page starts."""

    def __post_init__(self) -> None:
        _positive("max_input_rate_hz", self.max_input_rate_hz)
        _positive("deadman_s", self.deadman_s)
        _positive("snapshot_rate_hz", self.snapshot_rate_hz)
        if self.input_burst < 1:
            raise ValueError("input_burst must be >= 1")


@dataclass(frozen=True)
class StationConfig:
    """One station: a robot, a policy, the arbitration, the recorder."""

    station_id: str = "station-1"
    """Name of the station in links, the database and episode headers."""
    mode: str = "blendagger"
    """Arbitration mode at start (blendagger, hg_dagger, teleop, autonomous, ablations)."""
    arbitration: ArbitrationConfig = field(default_factory=ArbitrationConfig)
    """Arbitration parameters (beta, delta, lambda, deadzone, DoF groups)."""
    loop: LoopConfig = field(default_factory=LoopConfig)
    """Control-loop timing."""
    broker: BrokerConfig = field(default_factory=BrokerConfig)
    """Chunk broker: when to ask the policy, what to do when it fails."""
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    """Operator connections: rate limit, deadman, snapshot rate."""
    recorder_dir: Path = Path("var/episodes")
    """Folder the episodes are recorded into (relative: to the working directory)."""
    flush_interval_s: float = 1.0
    """Longest time recorded ticks stay unwritten, in (0, 1] [s]."""
    recorder: RecorderConfig = field(default_factory=RecorderConfig)  # disk guards
    max_episode_ticks: int | None = None
    """Episodes stop after this many ticks (None: no limit)."""
    planned_path_points: int = 16
    """Points of the policy's planned path sent in each snapshot."""
    camera_stale_limit_s: float | None = None
    """A camera frame older than this is stale and the robot holds (None: three control periods) [s]."""

    def __post_init__(self) -> None:
        if self.mode not in MODE_FROM_NAME:
            valid = ", ".join(sorted(MODE_FROM_NAME))
            raise ValueError(f"unknown arbitration mode {self.mode!r}; valid: {valid}")
        if not (0 < self.flush_interval_s <= 1.0):
            raise ValueError(
                f"flush_interval_s must be in (0, 1] (crash safety), got {self.flush_interval_s}"
            )
        if self.max_episode_ticks is not None and self.max_episode_ticks < 1:
            raise ValueError("max_episode_ticks must be >= 1")
        if not self.station_id:
            raise ValueError("station_id must not be empty")
        if self.camera_stale_limit_s is not None:
            _positive("camera_stale_limit_s", self.camera_stale_limit_s)

    @property
    def camera_stale_s(self) -> float:
        """The staleness limit of camera frames [s]: ``camera_stale_limit_s`` or three periods."""
        if self.camera_stale_limit_s is not None:
            return self.camera_stale_limit_s
        return DEFAULT_STALE_PERIODS * self.loop.period_s


@dataclass(frozen=True)
class ServerSettings:
    """The HTTP service around one station."""

    host: str = "127.0.0.1"
    """Address the HTTP server binds."""
    port: int = 8080
    """TCP port of the page, the REST API and the websocket."""
    var_dir: Path = Path("var")
    """Folder of the database, staff token, jobs and checkpoints."""
    staff_token: str = ""
    """Staff bearer token (default: $BLENDAGGER_STAFF_TOKEN, else <var_dir>/staff_token)."""
    static_dir: Path | None = None  # default: the web_client package's static folder
    scene_view: bool = False
    """Serve the 3D view (viser) of a MuJoCo station."""
    scene_view_port: int = 8081
    """TCP port of the 3D view."""
    checkpoint_roots: tuple[Path, ...] = ()
    """Folders checkpoints may be registered and loaded from (default: var/checkpoints, var/experiments)."""

    def __post_init__(self) -> None:
        if not 0 <= self.port < 65536:
            raise ValueError(f"port must be in [0, 65535], got {self.port}")
