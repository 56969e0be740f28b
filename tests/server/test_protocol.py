"""The wire protocol: every message round-trips; malformed, oversized and NaN frames are refused."""

from __future__ import annotations

import dataclasses

import msgpack
import numpy as np
import pytest

from server.core import protocol as p

OBS = {
    "robot0_eef_pos": np.arange(6, dtype=np.float32).reshape(2, 3),
    "agentview_image": np.zeros((2, 8, 8, 3), dtype=np.uint8),
}

EXAMPLES: list[p.Message] = [
    p.ServerMetadata(
        policy_name="cpu-small",
        checkpoint_id="abc",
        action_dim=7,
        horizon=16,
        n_action_steps=8,
        obs_history=2,
        observation_shapes={"robot0_eef_pos": (3,), "agentview_image": (8, 8, 3)},
    ),
    p.InferRequest(request_id=1, observation=OBS),
    p.InferReply(
        request_id=1,
        actions=np.linspace(-1, 1, 16 * 7).reshape(16, 7),
        confidence=0.8,
        uncertainty=0.2,
        timings_ms={"infer": 12.5},
        checkpoint_id="abc",
    ),
    p.ConfidenceRequest(request_id=2, observation={"robot0_eef_pos": np.zeros(3)}),
    p.ConfidenceReply(request_id=2, confidence=0.5, uncertainty=0.5, timings_ms={"knn": 0.1}),
    p.ResetRequest(request_id=3),
    p.LoadRequest(request_id=4, checkpoint_path="/tmp/ckpt"),
    p.Ack(request_id=4, detail="loaded"),
    p.OperatorInput(seq=7, twist=(0.1, -0.2, 0.3, 0.0, 0.0, -1.0), gripper=1.0, gripper_active=True),
    p.OperatorCommand(action=p.OperatorAction.CLAIM, client_time_ms=12.0),
    p.OperatorLinkReport(
        client_time_ms=1.5e12, rtt_ms=3.0, frame_delay_ms=40.0, event_loop_lag_ms=5.0, view_level=2
    ),
    p.StateSnapshot(
        tick=10,
        time_s=0.33,
        mode="blendagger",
        episode_state="running",
        group_names=("xy", "z", "rot"),
        alpha=(1.0, 0.5, 1.0),
        alpha_target=(1.0, 0.25, 1.0),
        similarity=(1.0, 0.9, 1.0),
        magnitude=(0.0, 0.5, 0.0),
        intervening=(False, True, False),
        confidence=0.9,
        holding=False,
        hold_reason="",
        controller="op-1",
        you_control=True,
        last_input_seq=7,
        ee_position=(0.1, 0.2, 0.3),
        planned_path=((0.1, 0.2, 0.3), (0.1, 0.2, 0.31)),
        latencies_ms={"policy": 20.0},
    ),
    p.ErrorMessage(code=p.ErrorCode.INVALID_FIELD, message="bad", request_id=9),
]


def _equal(a: object, b: object) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    return bool(a == b)


def test_every_message_type_has_an_example():
    assert {type(m) for m in EXAMPLES} == set(p.MESSAGE_TYPES)


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda m: m.TYPE)
def test_round_trip(message):
    decoded = p.decode(p.encode(message))
    assert type(decoded) is type(message)
    for f in dataclasses.fields(message):
        assert _equal(getattr(message, f.name), getattr(decoded, f.name)), f.name


def test_arrays_use_openpi_layout():
    frame = msgpack.unpackb(p.encode(EXAMPLES[1]), strict_map_key=False)
    encoded = frame["observation"]["robot0_eef_pos"]
    assert encoded[b"__ndarray__"] is True
    assert encoded[b"dtype"] == "<f4"
    assert list(encoded[b"shape"]) == [2, 3]
    assert encoded[b"data"] == OBS["robot0_eef_pos"].tobytes()


def test_openpi_encoded_arrays_decode():
    # Bytes exactly as openpi_client.msgpack_numpy produces them.
    array = np.arange(4, dtype="<f8")
    frame = msgpack.packb(
        {
            "type": "confidence",
            "v": p.PROTOCOL_VERSION,
            "request_id": 1,
            "observation": {
                "x": {b"__ndarray__": True, b"data": array.tobytes(), b"dtype": "<f8", b"shape": (4,)}
            },
        },
        use_bin_type=True,
    )
    message = p.decode_as(p.ConfidenceRequest, frame)
    np.testing.assert_array_equal(message.observation["x"], array)


def test_oversized_frame_refused():
    with pytest.raises(p.FrameTooLarge):
        p.decode(b"\x00" * 5000, max_bytes=p.OPERATOR_MAX_FRAME_BYTES)


@pytest.mark.parametrize(
    "frame",
    [
        b"",
        b"\xc1",  # never-used msgpack byte
        b"\x92\x01",  # truncated array
        msgpack.packb([1, 2, 3]),  # not a map
        msgpack.packb({"type": "operator_input"}),  # no version
        msgpack.packb({"type": "nope", "v": p.PROTOCOL_VERSION}),
        msgpack.packb({"type": "operator_input", "v": 999, "seq": 1, "twist": [0] * 6}),
        msgpack.packb({"type": "operator_input", "v": p.PROTOCOL_VERSION, "seq": 1}),  # missing
        msgpack.packb({"type": "operator_input", "v": p.PROTOCOL_VERSION, "seq": "1", "twist": [0] * 6}),
        msgpack.packb({"type": "operator_input", "v": p.PROTOCOL_VERSION, "seq": 1, "twist": [0] * 5}),
        msgpack.packb({"type": "operator_input", "v": p.PROTOCOL_VERSION, "seq": 1, "twist": [2.0] * 6}),
        msgpack.packb({"type": "operator_command", "v": p.PROTOCOL_VERSION, "action": "explode"}),
        msgpack.packb({"type": "reset", "v": p.PROTOCOL_VERSION, "request_id": True}),
    ],
)
def test_malformed_frames_refused_with_typed_error(frame):
    with pytest.raises(p.ProtocolError) as info:
        p.decode(frame)
    error = p.error_from_exception(info.value)
    assert p.decode(p.encode(error)).code == error.code  # the reply itself is a valid frame


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_nan_bearing_frames_refused(bad):
    twist = msgpack.packb(
        {"type": "operator_input", "v": p.PROTOCOL_VERSION, "seq": 1, "twist": [0, 0, bad, 0, 0, 0]}
    )
    with pytest.raises(p.InvalidField):
        p.decode(twist)
    arr = np.zeros(3)
    arr[1] = bad
    with pytest.raises(p.InvalidField):
        p.decode(p.packb({"type": "confidence", "v": 1, "request_id": 1, "observation": {"x": arr}}))
    with pytest.raises(p.InvalidField):
        p.encode(p.ConfidenceReply(request_id=1, confidence=bad, uncertainty=0.0, timings_ms={}))


def test_object_and_bad_arrays_refused():
    with pytest.raises(p.InvalidField):
        p.packb({"x": np.array([object()], dtype=object)})
    header = {b"__ndarray__": True, b"data": b"\x00" * 3, b"dtype": "<f8", b"shape": (4,)}
    frame = msgpack.packb({"type": "confidence", "v": 1, "request_id": 1, "observation": {"x": header}})
    with pytest.raises(p.MalformedFrame):
        p.decode(frame)
    obj = {b"__ndarray__": True, b"data": b"", b"dtype": "|O", b"shape": (0,)}
    frame = msgpack.packb({"type": "confidence", "v": 1, "request_id": 1, "observation": {"x": obj}})
    with pytest.raises(p.InvalidField):
        p.decode(frame)


def test_decode_as_checks_type():
    with pytest.raises(p.UnknownMessageType):
        p.decode_as(p.InferReply, p.encode(p.ResetRequest(request_id=1)))
