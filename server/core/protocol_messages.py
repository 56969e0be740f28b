"""The wire protocol's messages: one typed, frozen dataclass per message, and the error codes.

The codec that turns them into msgpack frames and back is ``server.core.protocol``, which
re-exports everything here; import from there. Operator-facing messages (``OperatorInput``,
``OperatorCommand``, ``StateSnapshot``) use plain float lists so a browser needs no ndarray codec.
Field type hints are the schema the decoder checks against, so they stay resolvable at runtime.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import ClassVar, Final

from server.core.msgpack_arrays import Array
from server.core.protocol_errors import InvalidField, ProtocolError

PROTOCOL_VERSION: Final = 1
OPERATOR_MAX_FRAME_BYTES: Final = 4 * 1024  # an operator frame is ~100 bytes
MAX_ERROR_MESSAGE_CHARS: Final = 300  # an ErrorMessage never echoes a large frame back


class ErrorCode(enum.Enum):
    """Codes carried by ``ErrorMessage``; a client can branch on them."""

    FRAME_TOO_LARGE = "frame_too_large"
    MALFORMED_FRAME = "malformed_frame"
    UNKNOWN_MESSAGE_TYPE = "unknown_message_type"
    VERSION_MISMATCH = "version_mismatch"
    INVALID_FIELD = "invalid_field"
    PROTOCOL_ERROR = "protocol_error"
    UNAUTHORIZED = "unauthorized"
    FORBIDDEN = "forbidden"
    RATE_LIMITED = "rate_limited"
    BAD_REQUEST = "bad_request"
    NOT_READY = "not_ready"
    INTERNAL = "internal"


@dataclass(frozen=True)
class Message:
    """Base class; subclasses set ``TYPE``."""

    TYPE: ClassVar[str] = ""


@dataclass(frozen=True)
class ServerMetadata(Message):
    """Sent by the policy worker as the first frame of every connection."""

    TYPE: ClassVar[str] = "server_metadata"
    policy_name: str
    checkpoint_id: str
    action_dim: int
    horizon: int  # T_p, actions per chunk
    n_action_steps: int  # T_a, actions executed before replanning
    obs_history: int  # T_o
    observation_shapes: dict[str, tuple[int, ...]]  # per key, one observation (no history)
    protocol_version: int = PROTOCOL_VERSION
    # A standing caveat about the served policy ("" for none), e.g. a LeRobot policy whose
    # confidence is fixed at C = 1; RemotePolicy.warning() passes it to the station's snapshot.
    # Optional, so workers and clients from before it still understand each other.
    warning: str = ""


@dataclass(frozen=True)
class InferRequest(Message):
    """Ask for an action chunk. Each observation array is (T_o, *shape), oldest first."""

    TYPE: ClassVar[str] = "infer"
    request_id: int
    observation: dict[str, Array]


@dataclass(frozen=True)
class InferReply(Message):
    TYPE: ClassVar[str] = "infer_reply"
    request_id: int
    # (horizon, action_dim), normalised to [-1, 1]; actions[0] is the action for the tick of the
    # newest observation in the request, actions[k] for k ticks after it.
    actions: Array
    confidence: float  # C = 1 - u_hat of the newest observation
    uncertainty: float  # u_hat
    timings_ms: dict[str, float]
    checkpoint_id: str
    # Optional (older workers leave them out): the raw k-th-neighbour distance d_k behind
    # ``confidence`` and the bounds (lo, hi) it was normalised with, u_hat = clip((d_k - lo) / (hi - lo)).
    knn_distance: float | None = None
    knn_bounds: tuple[float, float] | None = None


@dataclass(frozen=True)
class ConfidenceRequest(Message):
    """The cheap per-tick query: one observation (no history), confidence only."""

    TYPE: ClassVar[str] = "confidence"
    request_id: int
    observation: dict[str, Array]


@dataclass(frozen=True)
class ConfidenceReply(Message):
    TYPE: ClassVar[str] = "confidence_reply"
    request_id: int
    confidence: float
    uncertainty: float
    timings_ms: dict[str, float]


@dataclass(frozen=True)
class ResetRequest(Message):
    TYPE: ClassVar[str] = "reset"
    request_id: int


@dataclass(frozen=True)
class LoadRequest(Message):
    """Hot-load a checkpoint (a path on the worker's machine)."""

    TYPE: ClassVar[str] = "load"
    request_id: int
    checkpoint_path: str


@dataclass(frozen=True)
class Ack(Message):
    """Success reply to ``reset`` and ``load`` (``detail`` names the loaded checkpoint)."""

    TYPE: ClassVar[str] = "ack"
    request_id: int
    detail: str = ""


@dataclass(frozen=True)
class OperatorInput(Message):
    """The operator's device state, streamed at up to 120 Hz (latest wins).

    ``twist`` is (x, y, z, roll, pitch, yaw), each normalised to [-1, 1]; ``gripper`` is the
    normalised gripper command (-1 open, +1 closed); ``gripper_active`` says the operator is
    holding the gripper control now.
    """

    TYPE: ClassVar[str] = "operator_input"
    seq: int
    twist: tuple[float, ...]
    gripper: float = 0.0
    gripper_active: bool = False
    client_time_ms: float = 0.0

    def __post_init__(self) -> None:
        if len(self.twist) != 6:
            raise InvalidField(f"twist must have 6 values, got {len(self.twist)}")
        for name, value in (*zip("xyzRPY", self.twist, strict=True), ("gripper", self.gripper)):
            if not -1.0 <= value <= 1.0:
                raise InvalidField(f"operator {name} = {value} is outside [-1, 1]")
        if self.seq < 0:
            raise InvalidField("seq must be non-negative")


class OperatorAction(enum.Enum):
    """What an operator may ask of the station over the websocket."""

    CLAIM = "claim"  # take the control lease
    RELEASE = "release"  # give it back
    START_EPISODE = "start_episode"
    STOP_EPISODE = "stop_episode"
    PING = "ping"


@dataclass(frozen=True)
class OperatorCommand(Message):
    TYPE: ClassVar[str] = "operator_command"
    action: OperatorAction
    client_time_ms: float = 0.0


@dataclass(frozen=True)
class OperatorLinkReport(Message):
    """The page's own view of its link and load, about once a second; optional (older pages and the
    simulated operator never send it, and the station then judges input by receive time alone).

    ``client_time_ms``: epoch milliseconds when sent (the clock of ``OperatorInput.client_time_ms``);
    ``rtt_ms`` and ``rtt_min_ms``: the page's median and smallest recent ping round trip (0: not
    measured yet; the smallest is the one least delayed by a busy page); ``frame_delay_ms`` and
    ``event_loop_lag_ms``: the page's recent animation-frame delay and timer lag beyond their
    periods; ``view_level``: how far the page has degraded its 3D view and cameras (0: not at all).
    """

    TYPE: ClassVar[str] = "link_report"
    client_time_ms: float
    rtt_ms: float
    rtt_min_ms: float = 0.0
    frame_delay_ms: float = 0.0
    event_loop_lag_ms: float = 0.0
    view_level: int = 0

    def __post_init__(self) -> None:
        for name in ("rtt_ms", "rtt_min_ms", "frame_delay_ms", "event_loop_lag_ms"):
            if not getattr(self, name) >= 0.0:
                raise InvalidField(f"link_report {name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.view_level <= 9:
            raise InvalidField(f"link_report view_level must be in [0, 9], got {self.view_level}")


@dataclass(frozen=True)
class StateSnapshot(Message):
    """The station's state, published to every connected page at the control rate."""

    TYPE: ClassVar[str] = "state"
    tick: int
    time_s: float
    mode: str
    episode_state: str  # "idle" | "running" | "stopped" | ...
    group_names: tuple[str, ...]
    alpha: tuple[float, ...]  # (n_groups,)
    alpha_target: tuple[float, ...]
    similarity: tuple[float, ...]
    magnitude: tuple[float, ...]
    intervening: tuple[bool, ...]
    confidence: float
    holding: bool
    hold_reason: str
    controller: str  # who holds the control lease ("" for nobody)
    you_control: bool
    last_input_seq: int
    ee_position: tuple[float, ...] = ()  # (3,) metres, world frame
    human_command: tuple[float, ...] = ()  # (7,) normalised
    executed_command: tuple[float, ...] = ()  # (7,) normalised, after safety
    planned_path: tuple[tuple[float, ...], ...] = ()  # (k, 3) predicted EE positions
    latencies_ms: dict[str, float] = field(default_factory=dict)
    overruns: int = 0
    server_time_ms: float = 0.0
    deadman_tripped: bool = False  # the controller's input went stale: treated as no input
    episode_id: str = ""
    episode_tick: int = 0
    recorder_error: str = ""  # why recording is failing or failed ("" while it works): a banner
    camera_error: str = ""  # why cameras are stale or failed ("" while all are fresh): a banner
    stale_cameras: tuple[str, ...] = ()  # names of the stale cameras (the robot holds in an episode)
    policy_warning: str = ""  # a standing caveat about the policy (``Policy.warning``), e.g. C fixed at 1


@dataclass(frozen=True)
class ErrorMessage(Message):
    """A typed error. The connection stays open unless ``fatal``."""

    TYPE: ClassVar[str] = "error"
    code: ErrorCode
    message: str
    request_id: int = -1
    fatal: bool = False


MESSAGE_TYPES: Final[tuple[type[Message], ...]] = (
    ServerMetadata,
    InferRequest,
    InferReply,
    ConfidenceRequest,
    ConfidenceReply,
    ResetRequest,
    LoadRequest,
    Ack,
    OperatorInput,
    OperatorCommand,
    StateSnapshot,
    ErrorMessage,
    OperatorLinkReport,
)
MESSAGE_FROM_TYPE: Final[dict[str, type[Message]]] = {m.TYPE: m for m in MESSAGE_TYPES}


def error_from_exception(exc: ProtocolError, request_id: int = -1) -> ErrorMessage:
    """The ``ErrorMessage`` that answers a refused frame (message cut to ``MAX_ERROR_MESSAGE_CHARS``)."""
    text = str(exc)
    if len(text) > MAX_ERROR_MESSAGE_CHARS:
        text = text[: MAX_ERROR_MESSAGE_CHARS - 3] + "..."
    return ErrorMessage(code=ErrorCode(exc.code), message=text, request_id=request_id)
