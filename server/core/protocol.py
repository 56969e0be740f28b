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
values shortened. The message dataclasses (``server.core.protocol_messages``), the array codec
and the error tree (``server.core.protocol_errors``) are re-exported here: import everything from
this module.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import types
import typing
from typing import Any, Final, TypeVar, Union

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
from server.core.protocol_messages import (
    MAX_ERROR_MESSAGE_CHARS,
    MESSAGE_FROM_TYPE,
    MESSAGE_TYPES,
    OPERATOR_MAX_FRAME_BYTES,
    PROTOCOL_VERSION,
    Ack,
    ConfidenceReply,
    ConfidenceRequest,
    ErrorCode,
    ErrorMessage,
    InferReply,
    InferRequest,
    LoadRequest,
    Message,
    OperatorAction,
    OperatorCommand,
    OperatorInput,
    OperatorLinkReport,
    ResetRequest,
    ServerMetadata,
    StateSnapshot,
    error_from_exception,
)

__all__ = [  # the messages, the array codec and the error tree live in their own modules, re-exported here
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
    "OperatorLinkReport",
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
_INT64_MIN: Final = -(2**63)
_INT64_MAX: Final = 2**63 - 1

M = TypeVar("M", bound=Message)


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
