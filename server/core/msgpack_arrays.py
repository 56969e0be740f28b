"""msgpack with numpy arrays in openpi's ``msgpack_numpy`` layout, validated before allocation.

An array is a map with the bytes keys ``__ndarray__``, ``data`` (raw bytes, C order), ``dtype``
(``dtype.str``) and ``shape``; a numpy scalar is ``__npgeneric__``, ``data``, ``dtype``. Object,
void, complex, structured and zero-size dtypes are refused. Decoding trusts nothing: the dtype
must be a short dtype string, the shape at most ``MAX_NDIM`` non-negative integers, the element
count at most ``MAX_ARRAY_ELEMENTS`` and the data exactly shape x itemsize bytes, all checked
before numpy sees them (the array is then a view of the frame's bytes, nothing is allocated);
a scalar must fit its dtype (2**63 is not an int64). :func:`unpackb` raises a
``ProtocolError`` for every bad input, whatever msgpack or numpy raised underneath.
"""

from __future__ import annotations

import math
from typing import Any, Final

import msgpack
import numpy as np
import numpy.typing as npt

from server.core.protocol_errors import FrameTooLarge, InvalidField, MalformedFrame, ProtocolError, quote

DEFAULT_MAX_FRAME_BYTES: Final = 16 * 1024 * 1024  # policy traffic (images) fits easily
MAX_ARRAY_ELEMENTS: Final = 64 * 1024 * 1024
MAX_NDIM: Final = 32  # numpy's own limit is 64; no message needs more than 4
_MAX_DTYPE_CHARS: Final = 32
_REFUSED_DTYPE_KINDS: Final = ("V", "O", "c")

Array = npt.NDArray[Any]


def pack_array(obj: object) -> object:
    """msgpack ``default`` hook in openpi's layout."""
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in _REFUSED_DTYPE_KINDS:
        raise InvalidField(f"unsupported dtype {obj.dtype}")
    if isinstance(obj, np.ndarray):
        return {
            b"__ndarray__": True,
            b"data": np.ascontiguousarray(obj).tobytes(),
            b"dtype": obj.dtype.str,
            b"shape": obj.shape,
        }
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise InvalidField(f"cannot encode {type(obj).__name__}")


def unpack_array(obj: dict[Any, Any]) -> object:
    """msgpack ``object_hook`` in openpi's layout, validating what the peer sent."""
    if b"__ndarray__" in obj:
        return _array_from_wire(obj)
    if b"__npgeneric__" in obj:
        return _scalar_from_wire(obj)
    return obj


def _dtype_from_wire(value: object, what: str) -> np.dtype[Any]:
    """A plain dtype from its ``dtype.str``: no object, void, complex, structured or empty dtypes."""
    if not isinstance(value, str) or not 0 < len(value) <= _MAX_DTYPE_CHARS:
        raise MalformedFrame(f"{what}: dtype must be a dtype string such as '<f4', got {quote(value)}")
    try:
        dtype = np.dtype(value)
    except Exception as exc:  # numpy raises TypeError, ValueError, SyntaxError, OverflowError...
        raise MalformedFrame(f"{what}: bad dtype {quote(value)}: {type(exc).__name__}") from None
    if dtype.kind in _REFUSED_DTYPE_KINDS or dtype.itemsize == 0:
        raise InvalidField(f"{what}: unsupported dtype {quote(value)}")
    return dtype


def _array_from_wire(obj: dict[Any, Any]) -> Array:
    dtype = _dtype_from_wire(obj.get(b"dtype"), "ndarray")
    shape = obj.get(b"shape")
    if (
        not isinstance(shape, (list, tuple))
        or len(shape) > MAX_NDIM
        or not all(type(s) is int and 0 <= s <= MAX_ARRAY_ELEMENTS for s in shape)
    ):
        raise InvalidField(
            f"ndarray shape must be at most {MAX_NDIM} integers in [0, {MAX_ARRAY_ELEMENTS}], "
            f"got {quote(shape)}"
        )
    n_elements = math.prod(shape)
    if n_elements > MAX_ARRAY_ELEMENTS:
        raise InvalidField(f"ndarray of {n_elements} elements exceeds {MAX_ARRAY_ELEMENTS}")
    data = obj.get(b"data")
    if not isinstance(data, bytes) or len(data) != n_elements * dtype.itemsize:
        raise MalformedFrame(f"ndarray data does not match shape {quote(shape)} and dtype {dtype.str}")
    return np.frombuffer(data, dtype=dtype).reshape(shape)  # a view of the frame: nothing allocated


def _scalar_from_wire(obj: dict[Any, Any]) -> np.generic:
    dtype = _dtype_from_wire(obj.get(b"dtype"), "numpy scalar")
    data = obj.get(b"data")
    if not isinstance(data, (bool, int, float, str, bytes)):
        raise MalformedFrame(f"numpy scalar data must be a number, string or bytes, got {quote(data)}")
    if not _scalar_fits(dtype, data):
        raise InvalidField(f"numpy scalar {quote(data)} does not fit dtype {dtype.str}")
    try:
        value = dtype.type(data)
    except Exception as exc:  # e.g. OverflowError: 2**63 as int64
        raise InvalidField(
            f"numpy scalar {quote(data)} does not fit dtype {dtype.str}: {quote(str(exc))}"
        ) from None
    if not isinstance(value, np.generic):
        raise MalformedFrame(f"numpy scalar {quote(data)} of dtype {dtype.str} is not a scalar")
    return value


def _scalar_fits(dtype: np.dtype[Any], data: bool | int | float | str | bytes) -> bool:
    """``dtype.type(data)`` neither wraps around nor overflows (numpy only warns for those)."""
    kind = dtype.kind
    if kind in "iu":
        info = np.iinfo(dtype)
        return type(data) is int and int(info.min) <= data <= int(info.max)
    if kind == "f":
        if type(data) not in (int, float):
            return False
        number = float(data)  # msgpack ints are at most 2**64: no OverflowError
        return not math.isfinite(number) or abs(number) <= float(np.finfo(dtype).max)
    wanted = {"b": (bool,), "S": (str, bytes), "U": (str, bytes), "M": (int, str), "m": (int, str)}
    return type(data) in wanted.get(kind, ())


def packb(obj: object) -> bytes:
    """msgpack with openpi-layout arrays (for payloads outside the typed messages)."""
    out: bytes = msgpack.packb(obj, default=pack_array, use_bin_type=True)
    return out


def unpackb(data: bytes, max_bytes: int = DEFAULT_MAX_FRAME_BYTES) -> object:
    """msgpack with openpi-layout arrays; raises ``ProtocolError`` (and nothing else) for bad input."""
    if len(data) > max_bytes:
        raise FrameTooLarge(f"frame of {len(data)} bytes exceeds the limit of {max_bytes}")
    try:
        return msgpack.unpackb(
            data,
            object_hook=unpack_array,
            raw=False,
            strict_map_key=False,
        )
    except ProtocolError:
        raise
    except Exception as exc:  # msgpack's own errors, unhashable keys, bad UTF-8, too deep...
        raise MalformedFrame(f"not a msgpack frame: {type(exc).__name__}: {quote(str(exc))}") from None
