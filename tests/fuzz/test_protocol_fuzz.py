"""Property-based fuzzing of the wire protocol (operator and worker messages alike).

The property: for any input, ``decode`` returns a message or raises a ``ProtocolError``, never
anything else; the typed error turns into an ``ErrorMessage`` that encodes and stays short; a
message that decodes re-encodes and decodes to the same type. Inputs: arbitrary bytes,
arbitrary msgpack structures (with numpy array and scalar headers of every shape), and
mutations of valid frames of every message type in ``MESSAGE_TYPES`` (fields replaced,
deleted, array headers corrupted, bytes flipped, cut or inserted). A live test sends a few
hundred hostile frames to the operator websocket of the real app on a real port: the socket is
never dropped (1006) and the app stays healthy. Derandomized, with budgets that keep this
file at about 20 s.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time
import types
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from server.core import protocol as p
from tests.live_server import ABNORMAL_CLOSURE, LiveApp, OperatorClient

# A numpy warning while decoding is a finding too (only those: a ResourceWarning that another
# test leaves for the garbage collector must not fail these tests).
pytestmark = [
    pytest.mark.filterwarnings("error::RuntimeWarning"),
    pytest.mark.filterwarnings("error::UserWarning"),
]
FUZZ = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
MAX_ERROR_FRAME_BYTES = 1024
INT64_MIN, UINT64_MAX = -(2**63), 2**64 - 1

# --------------------------------------------------------------------- the property


def check_decode(data: bytes, max_bytes: int = p.DEFAULT_MAX_FRAME_BYTES) -> p.Message | None:
    """``decode(data)``: a message, or None after a typed error; anything else fails the test."""
    try:
        message = p.decode(data, max_bytes)
    except p.ProtocolError as exc:
        reply = p.encode(p.error_from_exception(exc))
        assert len(reply) <= MAX_ERROR_FRAME_BYTES, f"error reply of {len(reply)} bytes: {exc}"
        return None
    again = p.decode(p.encode(message))
    assert type(again) is type(message)
    return message


def check_both_limits(data: bytes) -> None:
    """The worker's limit and the operator socket's."""
    check_decode(data)
    check_decode(data, p.OPERATOR_MAX_FRAME_BYTES)


# --------------------------------------------------------------------- strategies

DTYPE_STRINGS = ["<f8", "<f4", ">f8", "|u1", "<i8", "|b1", "<U3", "|S2", "<M8[s]", "|O", "|V8", "<c16"]
WEIRD_DTYPES = st.one_of(
    st.sampled_from([*DTYPE_STRINGS, "f8,f8", "(2,)f8", "(1000000000,1000000000)f8", "S2147483647", ""]),
    st.text(max_size=12),
    st.integers(INT64_MIN, UINT64_MAX),
    st.lists(st.lists(st.text(max_size=3), max_size=3), max_size=2),
)
SHAPE_ITEMS = st.one_of(
    st.integers(-2, 8),
    st.integers(INT64_MIN, UINT64_MAX),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=3),
    st.none(),
)
SHAPES = st.one_of(st.lists(SHAPE_ITEMS, max_size=40), SHAPE_ITEMS, st.binary(max_size=8))
LEAVES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(INT64_MIN, UINT64_MAX),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.binary(max_size=64),
    st.builds(msgpack.ExtType, st.integers(0, 127), st.binary(max_size=16)),
)
NDARRAY_HEADERS = st.fixed_dictionaries(
    {b"__ndarray__": st.just(True)},
    optional={b"data": st.one_of(st.binary(max_size=64), LEAVES), b"dtype": WEIRD_DTYPES, b"shape": SHAPES},
)
NPGENERIC_HEADERS = st.fixed_dictionaries(
    {b"__npgeneric__": st.just(True)},
    optional={
        b"data": st.one_of(LEAVES, st.integers(INT64_MIN, UINT64_MAX)),
        b"dtype": WEIRD_DTYPES,
    },
)
KEYS = st.one_of(st.text(max_size=12), st.binary(max_size=4), st.integers(-5, 5))
STRUCTURES = st.recursive(
    st.one_of(LEAVES, NDARRAY_HEADERS, NPGENERIC_HEADERS),
    lambda children: st.one_of(st.lists(children, max_size=6), st.dictionaries(KEYS, children, max_size=6)),
    max_leaves=30,
)
TYPE_NAMES = st.one_of(st.sampled_from(sorted(p.MESSAGE_FROM_TYPE)), LEAVES)


@st.composite
def typed_maps(draw: st.DrawFn) -> dict[Any, Any]:
    """A map that names a message type and protocol version, with arbitrary fields."""
    cls = draw(st.sampled_from(p.MESSAGE_TYPES))
    fields = {f.name: draw(STRUCTURES) for f in dataclasses.fields(cls) if draw(st.booleans())}
    return {"type": cls.TYPE, "v": p.PROTOCOL_VERSION, **fields}


def _array_strategy() -> st.SearchStrategy[p.Array]:
    dtypes = st.sampled_from([np.float64, np.float32, np.uint8, np.int64, np.bool_])
    return dtypes.flatmap(
        lambda dt: hnp.arrays(
            dt,
            hnp.array_shapes(min_dims=0, max_dims=3, max_side=4),
            elements=st.floats(-1.0, 1.0, width=32) if np.dtype(dt).kind == "f" else None,
        )
    )


def value_for(hint: Any) -> st.SearchStrategy[Any]:  # noqa: PLR0911
    """A valid value for a message field of type ``hint``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return st.one_of(*(value_for(a) for a in args if a is not type(None)))
    if hint is bool:
        return st.booleans()
    if hint is int:
        return st.integers(0, 2**31)
    if hint is float:
        return st.floats(-1.0, 1.0)
    if hint is str:
        return st.text(max_size=16)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        return st.sampled_from(list(hint))
    if hint is p.Array or origin is np.ndarray:
        return _array_strategy()
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return st.sampled_from([0, 1, 3, 6, 7]).flatmap(
            lambda n: st.lists(value_for(args[0]), min_size=n, max_size=n).map(tuple)
        )
    if origin is tuple:
        return st.tuples(*(value_for(a) for a in args))
    if origin is dict:
        return st.dictionaries(value_for(args[0]), value_for(args[1]), max_size=3)
    raise AssertionError(f"no strategy for field type {hint}")


def _construct(cls: type[p.Message], kwargs: dict[str, Any]) -> p.Message | None:
    try:
        return cls(**kwargs)
    except p.ProtocolError:  # e.g. a twist of 3 values: not a valid message, drawn again
        return None


# Fields whose message checks more than their type (``OperatorInput.twist`` has 6 values;
# ``OperatorLinkReport``'s times are >= 0 and its view level in [0, 9]).
_LINK_TIMES = dict.fromkeys(
    ("rtt_ms", "rtt_min_ms", "frame_delay_ms", "event_loop_lag_ms"), st.floats(0.0, 1e4)
)
FIELD_STRATEGIES = {
    "twist": st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6).map(tuple),
    **_LINK_TIMES,
    "view_level": st.integers(0, 9),
}


def messages(cls: type[p.Message]) -> st.SearchStrategy[p.Message]:
    """Valid instances of one message type, from its fields' type hints."""
    hints = typing.get_type_hints(cls)
    fields = {
        f.name: FIELD_STRATEGIES[f.name] if f.name in FIELD_STRATEGIES else value_for(hints[f.name])
        for f in dataclasses.fields(cls)
    }
    return st.fixed_dictionaries(fields).map(lambda kw: _construct(cls, kw)).filter(lambda m: m is not None)  # type: ignore[return-value]


@st.composite
def mutated_payloads(draw: st.DrawFn, cls: type[p.Message]) -> dict[Any, Any]:
    """A valid frame of ``cls``, unpacked raw, with 1-3 of its entries (or array headers) changed."""
    payload: dict[Any, Any] = msgpack.unpackb(p.encode(draw(messages(cls))), raw=False, strict_map_key=False)
    for _ in range(draw(st.integers(1, 3))):
        key = draw(st.sampled_from([*payload, "extra"]))
        match draw(st.sampled_from(["replace", "delete", "array", "typed"])):
            case "replace":
                payload[key] = draw(STRUCTURES)
            case "delete":
                payload.pop(key, None)
            case "array":
                payload[key] = draw(st.one_of(NDARRAY_HEADERS, NPGENERIC_HEADERS, st.lists(NDARRAY_HEADERS)))
            case "typed":
                payload[key] = _corrupt_headers(payload.get(key), draw)
    return payload


def _corrupt_headers(value: Any, draw: st.DrawFn) -> Any:
    """Replace shape, dtype or data of every array header inside ``value``."""
    if isinstance(value, dict):
        if b"__ndarray__" in value:
            part = draw(st.sampled_from([b"shape", b"dtype", b"data"]))
            strategy = {b"shape": SHAPES, b"dtype": WEIRD_DTYPES, b"data": st.binary(max_size=64)}[part]
            return {**value, part: draw(strategy)}
        return {k: _corrupt_headers(v, draw) for k, v in value.items()}
    if isinstance(value, list):
        return [_corrupt_headers(v, draw) for v in value]
    return draw(STRUCTURES)


@st.composite
def mutated_bytes(draw: st.DrawFn) -> bytes:
    """A valid frame of any message type with bytes flipped, cut out or inserted."""
    cls = draw(st.sampled_from(p.MESSAGE_TYPES))
    frame = bytearray(p.encode(draw(messages(cls))))
    for _ in range(draw(st.integers(1, 4))):
        at = draw(st.integers(0, len(frame)))
        match draw(st.sampled_from(["flip", "cut", "insert", "truncate"])):
            case "flip" if at < len(frame):
                frame[at] ^= draw(st.integers(1, 255))
            case "cut":
                del frame[at : at + draw(st.integers(1, 8))]
            case "insert":
                frame[at:at] = draw(st.binary(min_size=1, max_size=8))
            case _:
                del frame[at:]
    return bytes(frame)


def _pack(value: Any) -> bytes:
    data: bytes = msgpack.packb(value, use_bin_type=True)
    return data


# --------------------------------------------------------------------- decode properties

HOSTILE: list[bytes] = [
    _pack(
        {
            "type": "operator_input",
            "v": 1,
            "seq": 1,
            "twist": {b"__ndarray__": True, b"data": b"", b"dtype": "<f8", b"shape": [math.inf]},
        }
    ),
    _pack(
        {
            "type": "operator_input",
            "v": 1,
            "twist": [0.0] * 6,
            "seq": {b"__npgeneric__": True, b"data": 2**63, b"dtype": "<i8"},
        }
    ),
    _pack(
        {
            "type": "infer",
            "v": 1,
            "request_id": 1,
            "observation": {
                "x": {b"__ndarray__": True, b"data": b"", b"dtype": "<f8", b"shape": [2**62, 2**62]}
            },
        }
    ),
    _pack(
        {
            "type": "infer",
            "v": 1,
            "request_id": 1,
            "observation": {"x": {b"__ndarray__": True, b"data": b"", b"dtype": "<f8", b"shape": [1] * 40}},
        }
    ),
    _pack(
        {
            "type": "infer",
            "v": 1,
            "request_id": 1,
            "observation": {"x": {b"__npgeneric__": True, b"data": 2**40, b"dtype": "|V1"}},
        }
    ),
    _pack({"type": "infer", "v": 1, "request_id": 2**64 - 1, "observation": {}}),
    _pack({"type": "ack", "v": 1, "request_id": 1, "detail": "x" * 3000}),
    _pack({"type": "x" * 3000, "v": 1}),
    b"\x91" * 100_000,
    b"\x81" * 50_000,
]


def test_the_two_frames_of_the_attack_get_typed_errors() -> None:
    """Issue 13, item 7: these raised OverflowError and dropped the socket."""
    for frame in HOSTILE[:2]:
        with pytest.raises(p.ProtocolError):
            p.decode(frame, p.OPERATOR_MAX_FRAME_BYTES)


@pytest.mark.parametrize("frame", HOSTILE, ids=range(len(HOSTILE)))
def test_hostile_frames_decode_or_raise_a_typed_error(frame: bytes) -> None:
    check_both_limits(frame)


@FUZZ
@given(st.binary(max_size=512))
@example(b"\xdd\xff\xff\xff\xff")  # array32 claiming 4 billion items
@example(b"\xdf\xff\xff\xff\xff")  # map32 likewise
@example(b"\xc7\x03\xff\x00\x00\x00")  # a timestamp extension of an invalid length
@example(b"\xd7\xff" + b"\xff" * 8)  # a timestamp64 with nanoseconds out of range
def test_arbitrary_bytes(data: bytes) -> None:
    check_both_limits(data)


@FUZZ
@given(st.one_of(STRUCTURES, typed_maps()))
def test_arbitrary_msgpack_structures(value: Any) -> None:
    check_both_limits(_pack(value))


@settings(FUZZ, max_examples=60)
@given(data=st.data())
@pytest.mark.parametrize("cls", p.MESSAGE_TYPES, ids=lambda c: c.TYPE)
def test_mutations_of_every_message_type(cls: type[p.Message], data: st.DataObject) -> None:
    valid = p.encode(data.draw(messages(cls)))
    assert isinstance(p.decode(valid), cls)
    check_both_limits(_pack(data.draw(mutated_payloads(cls))))


@FUZZ
@given(mutated_bytes())
def test_byte_mutations_of_valid_frames(frame: bytes) -> None:
    check_both_limits(frame)


# --------------------------------------------------------------------- over a live socket


def hostile_operator_frames(n: int, seed: int = 13) -> Iterator[bytes]:
    """``n`` frames: the attack's two, the hostile list, then seeded mutations of valid frames."""
    rng = np.random.default_rng(seed)
    yield from HOSTILE[:8]
    valid = [
        p.encode(p.OperatorInput(seq=1, twist=(0.1,) * 6)),
        p.encode(p.OperatorCommand(p.OperatorAction.PING)),
        p.encode(p.InferRequest(1, {"x": np.zeros((2, 3), np.float32)})),
        p.encode(p.ErrorMessage(p.ErrorCode.INTERNAL, "x")),
    ]
    for i in range(n - 8):
        frame = bytearray(valid[i % len(valid)])
        for _ in range(int(rng.integers(1, 4))):
            at = int(rng.integers(0, len(frame)))
            if rng.random() < 0.5:
                frame[at] = int(rng.integers(0, 256))
            else:
                frame[at:at] = rng.bytes(int(rng.integers(1, 9)))
        yield bytes(frame)


@pytest.fixture
def live(tmp_path: Path) -> Iterator[LiveApp]:
    with LiveApp(tmp_path) as app:
        yield app


def test_live_operator_socket_survives_fuzzed_frames(live: LiveApp) -> None:
    token = live.create_session(ttl_s=600)["token"]
    client = OperatorClient(live.ws_url(token))
    try:
        client.send(p.OperatorCommand(p.OperatorAction.CLAIM))
        client.wait_for(p.Ack, detail="lease claimed")
        for frame in hostile_operator_frames(300):
            assert client.send(frame), f"socket closed ({client.close_code}) after {frame[:40]!r}"
            time.sleep(0.002)
        assert client.send(p.OperatorCommand(p.OperatorAction.PING, client_time_ms=42.0))
        client.wait_for(p.Ack, detail="pong 42.0")
        assert not client.wait_closed(0.0), f"closed with {client.close_code}"
        errors = {m.code for m in client.frames if isinstance(m, p.ErrorMessage)}
        assert p.ErrorCode.MALFORMED_FRAME in errors and p.ErrorCode.INVALID_FIELD in errors
    finally:
        client.close()
    assert client.close_code != ABNORMAL_CLOSURE
    huge = OperatorClient(live.ws_url(token))  # above the websocket layer's limit: a clear close code
    try:
        huge.send(b"\x00" * 200_000)
        assert huge.wait_closed(5.0)
        assert huge.close_code == 1009, huge.close_code  # message too big
    finally:
        huge.close()
    assert live.http.get("/api/station", headers=live.staff).status_code == 200
    assert live.http.get("/metrics").status_code == 200
    assert live.station.loop_alive
    requested = np.asarray(live.adapter.requested)
    assert np.isfinite(requested).all() and np.abs(requested).max(initial=0.0) <= 1.0


def test_a_flooding_socket_is_paced_and_others_are_still_answered(live: LiveApp) -> None:
    """A flood is read at ``FRAME_RATE_FACTOR`` x the input limit: it cannot hold the event loop."""
    token = live.create_session(ttl_s=600)["token"]
    flood, other = OperatorClient(live.ws_url(token)), OperatorClient(live.ws_url(token))
    try:
        n_frames = 400  # ~0.7 s at 480 frames/s after the burst; a few ms unpaced
        start_s = time.monotonic()
        for _ in range(n_frames):
            flood.send(HOSTILE[0])
        flood.send(p.OperatorCommand(p.OperatorAction.PING, client_time_ms=1.0))
        time.sleep(0.05)
        other.send(p.OperatorCommand(p.OperatorAction.PING, client_time_ms=2.0))
        other.wait_for(p.Ack, timeout_s=5.0, detail="pong 2.0")
        answered_other_s = time.monotonic() - start_s
        flood.wait_for(p.Ack, timeout_s=10.0, detail="pong 1.0")
        answered_flood_s = time.monotonic() - start_s
    finally:
        flood.close()
        other.close()
    assert answered_flood_s > 0.5, f"{n_frames} frames handled in {answered_flood_s:.2f} s: not paced"
    assert answered_other_s < answered_flood_s - 0.2, (answered_other_s, answered_flood_s)
    assert ABNORMAL_CLOSURE not in (flood.close_code, other.close_code)
