"""The wire protocol: one typed, frozen dataclass per message, encoded with msgpack.

Shared by the policy worker, the teleoperation server and the browser page. Imports neither
torch nor FastAPI.

Frame layout: a msgpack map ``{"type": <message type>, "v": PROTOCOL_VERSION, <fields>...}``.
numpy arrays are encoded exactly as openpi's ``msgpack_numpy`` does (a map with the bytes keys
``__ndarray__``, ``data`` (raw bytes, C order), ``dtype`` (``dtype.str``) and ``shape``), so
openpi clients and servers can exchange arrays with ours. Object, void and complex dtypes are
refused, as are NaN/inf in float fields and arrays. Operator-facing messages (``OperatorInput``,
``OperatorCommand``, ``StateSnapshot``) use plain float lists so a browser needs no ndarray codec.

Decoding never trusts the peer: a frame over the size limit, bytes that are not msgpack, a
missing or unknown type, a field of the wrong type, an integer outside int64, or a non-finite
number raise a subclass of ``ProtocolError``; the caller answers with an ``ErrorMessage`` and
keeps the connection open. Array headers are checked before anything is allocated
(``server.core.msgpack_arrays``), and :func:`decode` turns any other exception raised while
decoding (a numpy or msgpack corner case nobody foresaw) into ``MalformedFrame``: a peer can
never make decoding raise anything but a ``ProtocolError``. Error messages quote the peer's
values shortened. The array codec and the error tree (``server.core.protocol_errors``) are
re-exported here: import everything from this module.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar, Final, TypeVar, Union

import numpy as np

from server.core.msgpack_arrays import (
    DEFAULT_MAX_FRAME_BYTES,
    Array,
    pack_array,
    packb,
    unpack_array,
    unpackb,
)
from server.core.protocol_errors import (
    FrameTooLarge,
    InvalidField,
    MalformedFrame,
    ProtocolError,
    UnknownMessageType,
    VersionMismatch,
    quote,
)

__all__ = [  # the array codec and the error tree live in their own modules and are re-exported here
    "DEFAULT_MAX_FRAME_BYTES",
    "MAX_ERROR_MESSAGE_CHARS",
    "MESSAGE_FROM_TYPE",
    "MESSAGE_TYPES",
    "OPERATOR_MAX_FRAME_BYTES",
    "PROTOCOL_VERSION",
    "Ack",
    "Array",
    "ConfidenceReply",
    "ConfidenceRequest",
    "ErrorCode",
    "ErrorMessage",
    "FrameTooLarge",
    "InferReply",
    "InferRequest",
    "InvalidField",
    "LoadRequest",
    "MalformedFrame",
    "Message",
    "OperatorAction",
    "OperatorCommand",
    "OperatorInput",
    "ProtocolError",
    "ResetRequest",
    "ServerMetadata",
    "StateSnapshot",
    "UnknownMessageType",
    "VersionMismatch",
    "decode",
    "decode_as",
    "decode_payload",
    "encode",
    "error_from_exception",
    "from_fields",
    "pack_array",
    "packb",
    "unpack_array",
    "unpackb",
]

PROTOCOL_VERSION: Final = 1
OPERATOR_MAX_FRAME_BYTES: Final = 4 * 1024  # an operator frame is ~100 bytes
_INT64_MIN: Final = -(2**63)
_INT64_MAX: Final = 2**63 - 1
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


# --------------------------------------------------------------------------------- messages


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
)
MESSAGE_FROM_TYPE: Final[dict[str, type[Message]]] = {m.TYPE: m for m in MESSAGE_TYPES}

M = TypeVar("M", bound=Message)


def error_from_exception(exc: ProtocolError, request_id: int = -1) -> ErrorMessage:
    """The ``ErrorMessage`` that answers a refused frame (message cut to ``MAX_ERROR_MESSAGE_CHARS``)."""
    text = str(exc)
    if len(text) > MAX_ERROR_MESSAGE_CHARS:
        text = text[: MAX_ERROR_MESSAGE_CHARS - 3] + "..."
    return ErrorMessage(code=ErrorCode(exc.code), message=text, request_id=request_id)


# ------------------------------------------------------------------------ message codec


def encode(message: Message) -> bytes:
    """Encode a message to one binary frame."""
    payload: dict[str, object] = {"type": message.TYPE, "v": PROTOCOL_VERSION}
    for f in dataclasses.fields(message):
        payload[f.name] = _to_wire(getattr(message, f.name))
    return packb(payload)


def decode(data: bytes, max_bytes: int = DEFAULT_MAX_FRAME_BYTES) -> Message:
    """Decode and validate one frame into its message. Raises a ``ProtocolError``, nothing else."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MalformedFrame(f"a frame is bytes, got {type(data).__name__}")
    return decode_payload(unpackb(data if isinstance(data, bytes) else bytes(data), max_bytes))


def decode_payload(payload: object) -> Message:
    """The message of an already unpacked frame (``unpackb``'s result). Raises a ``ProtocolError``."""
    try:
        if not isinstance(payload, dict):
            raise MalformedFrame(f"a frame must be a map, got {type(payload).__name__}")
        version = payload.get("v")
        if type(version) is not int or version != PROTOCOL_VERSION:
            raise VersionMismatch(f"protocol version {quote(version)}; this side speaks {PROTOCOL_VERSION}")
        kind = payload.get("type")
        cls = MESSAGE_FROM_TYPE.get(kind) if isinstance(kind, str) else None
        if cls is None:
            valid = ", ".join(sorted(MESSAGE_FROM_TYPE))
            raise UnknownMessageType(f"unknown message type {quote(kind)}; valid: {valid}")
        return from_fields(cls, payload)
    except ProtocolError:
        raise
    except Exception as exc:  # the contract: a peer never makes decoding raise anything else
        raise MalformedFrame(f"undecodable frame: {type(exc).__name__}: {quote(str(exc))}") from None


def decode_as(cls: type[M], data: bytes, max_bytes: int = DEFAULT_MAX_FRAME_BYTES) -> M:
    """Decode a frame that must be of one message type."""
    message = decode(data, max_bytes)
    if not isinstance(message, cls):
        raise UnknownMessageType(f"expected {cls.TYPE!r}, got {message.TYPE!r}")
    return message


@functools.cache
def _field_specs(cls: type[Message]) -> tuple[tuple[str, Any, bool], ...]:
    """(name, type hint, required) per field; resolving hints is slow, so it is done once."""
    hints = typing.get_type_hints(cls)
    return tuple(
        (
            f.name,
            hints[f.name],
            f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING,
        )
        for f in dataclasses.fields(cls)
    )


def from_fields(cls: type[M], payload: dict[Any, Any]) -> M:
    """Build ``cls`` from a decoded map, checking every field's type."""
    kwargs: dict[str, object] = {}
    for name, hint, required in _field_specs(cls):  # type: ignore[arg-type]
        if name not in payload:
            if required:
                raise InvalidField(f"{cls.TYPE}: missing field {name!r}")
            continue
        kwargs[name] = _from_wire(hint, payload[name], f"{cls.TYPE}.{name}")
    try:
        return cls(**kwargs)
    except ProtocolError:
        raise
    except Exception as exc:
        raise InvalidField(f"{cls.TYPE}: {type(exc).__name__}: {quote(str(exc))}") from None


def _to_wire(value: object) -> object:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, dict):
        return {k: _to_wire(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [_to_wire(v) for v in value]
    if isinstance(value, np.ndarray):
        _check_finite_array(value, "array")
        return value
    if isinstance(value, float) and not math.isfinite(value):
        raise InvalidField(f"non-finite float {value}")
    return value


def _check_finite_array(array: Array, where: str) -> None:
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        raise InvalidField(f"{where} contains NaN or inf")


def _from_wire(hint: Any, value: object, where: str) -> object:  # noqa: PLR0911, PLR0912
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _from_wire(inner[0], value, where)
    if hint is bool:
        if not isinstance(value, bool):
            raise InvalidField(f"{where} must be a bool")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InvalidField(f"{where} must be an integer")
        if not _INT64_MIN <= value <= _INT64_MAX:
            raise InvalidField(f"{where} = {value} is outside int64")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InvalidField(f"{where} must be a number")
        number = float(value)
        if not math.isfinite(number):
            raise InvalidField(f"{where} is NaN or inf")
        return number
    if hint is str:
        if not isinstance(value, str):
            raise InvalidField(f"{where} must be a string")
        return value
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        try:
            return hint(value)
        except (TypeError, ValueError):
            valid = ", ".join(str(m.value) for m in hint)
            raise InvalidField(f"{where} = {quote(value)} is not one of: {valid}") from None
    if hint is Array or origin is np.ndarray:
        if not isinstance(value, np.ndarray):
            raise InvalidField(f"{where} must be an array")
        _check_finite_array(value, where)
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise InvalidField(f"{where} must be a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_from_wire(args[0], v, where) for v in value)
        if len(args) != len(value):
            raise InvalidField(f"{where} must have {len(args)} items")
        return tuple(_from_wire(a, v, where) for a, v in zip(args, value, strict=True))
    if origin is dict:
        if not isinstance(value, dict):
            raise InvalidField(f"{where} must be a map")
        key_hint, value_hint = args
        return {
            _from_wire(key_hint, k, where): _from_wire(value_hint, v, f"{where}[{quote(k)}]")
            for k, v in value.items()
        }
    raise InvalidField(f"{where}: unsupported field type {hint}")  # pragma: no cover
