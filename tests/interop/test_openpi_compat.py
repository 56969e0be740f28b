"""The openpi observation-key mapping and frame checks (``policy_worker.openpi_compat``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from policy_worker.errors import ObservationError, RemotePolicyError
from policy_worker.openpi_compat import (
    OpenPiLink,
    actions_from_reply,
    flatten,
    policy_observation,
    reply_confidence,
)

SHAPES = {"eef": (3,), "grip": (2,), "cam_image": (4, 5, 3)}


def test_keys_prefixes_nesting_and_state_split() -> None:
    image = np.arange(60, dtype=np.uint8).reshape(4, 5, 3)
    direct = policy_observation({"eef": np.ones(3), "grip": np.zeros(2), "cam_image": image}, SHAPES)
    assert {k: v.shape for k, v in direct.items()} == {
        "eef": (1, 3),
        "grip": (1, 2),
        "cam_image": (1, 4, 5, 3),
    }
    nested = policy_observation(
        {
            "observation": {"eef": np.ones(3), "grip": np.zeros(2)},
            "observation.cam_image": image,
            "prompt": "x",
        },
        SHAPES,
    )
    np.testing.assert_array_equal(nested["cam_image"][0], image)
    split = policy_observation({"observation/state": np.arange(5.0), "cam_image": image}, SHAPES)
    np.testing.assert_array_equal(split["eef"][0], [0, 1, 2])
    np.testing.assert_array_equal(split["grip"][0], [3, 4])
    history = policy_observation(
        {"state": np.arange(10.0).reshape(2, 5), "cam_image": np.stack([image] * 2)}, SHAPES
    )
    assert history["eef"].shape == (2, 3) and history["cam_image"].shape == (2, 4, 5, 3)


def test_channel_first_and_float_images_become_hwc_uint8() -> None:
    hwc = np.random.default_rng(0).integers(0, 256, (4, 5, 3)).astype(np.uint8)
    chw_float = np.moveaxis(hwc, -1, 0).astype(np.float64) / 255.0
    out = policy_observation({"eef": np.ones(3), "grip": np.zeros(2), "cam_image": chw_float}, SHAPES)
    assert out["cam_image"].dtype == np.uint8 and out["cam_image"].shape == (1, 4, 5, 3)
    assert np.abs(out["cam_image"][0].astype(int) - hwc.astype(int)).max() <= 1
    with pytest.raises(ObservationError, match=r"float image must hold values in \[0, 1\]"):
        policy_observation({"eef": np.ones(3), "grip": np.zeros(2), "cam_image": chw_float * 255}, SHAPES)


def test_bad_observations_are_refused_with_reasons() -> None:
    image = np.zeros((4, 5, 3), np.uint8)
    cases: list[tuple[dict[Any, Any], str]] = [
        ({"grip": np.zeros(2), "cam_image": image}, "lacks 'eef' or 'observation/eef'"),
        ({"eef": np.ones(4), "grip": np.zeros(2), "cam_image": image}, r"'eef' has shape \(4,\)"),
        ({"eef": "abc", "grip": np.zeros(2), "cam_image": image}, "numeric array"),
        ({"state": np.zeros(4), "cam_image": image}, "state vector must have 5 values"),
        ({1: np.zeros(3)}, "keys must be strings"),
        ({"eef": np.ones((0, 3)), "grip": np.zeros((0, 2)), "cam_image": image[None][:0]}, "has shape"),
    ]
    for frame, reason in cases:
        with pytest.raises(ObservationError, match=reason):
            policy_observation(frame, SHAPES)
    deep: dict[str, Any] = {"x": np.zeros(1)}
    for _ in range(10):
        deep = {"a": deep}
    with pytest.raises(ObservationError, match="nested deeper"):
        flatten(deep)


def test_station_side_link() -> None:
    obs = [{"eef": np.full(3, float(t)), "cam_image": np.zeros((4, 5, 3), np.uint8)} for t in range(3)]
    link = OpenPiLink(obs_history=4, images_chw=True, rename={"cam_image": "observation/image"})
    sent = link.to_openpi(obs)
    assert sent["eef"].shape == (4, 3) and sent["observation/image"].shape == (4, 3, 4, 5)
    np.testing.assert_array_equal(sent["eef"][:, 0], [0, 0, 1, 2])  # padded with the oldest step
    assert OpenPiLink().to_openpi(obs)["eef"][0] == 2.0  # one observation: the newest
    with pytest.raises(ObservationError, match="state key 'nope'"):
        OpenPiLink(state_key="s", state_keys=("nope",)).to_openpi(obs)
    for bad in [
        {"n_action_steps": 0},
        {"obs_history": 0},
        {"state_keys": ("eef",)},
        {"rename": {"a": "x", "b": "x"}},
        {"rename": {"a": "s"}, "state_key": "s", "state_keys": ("eef",)},
    ]:
        with pytest.raises(ValueError):
            OpenPiLink(**bad)  # type: ignore[arg-type]


def test_replies() -> None:
    assert actions_from_reply({"actions": np.zeros((5, 7), np.float32)}, 7).dtype == np.float64
    for reply, reason in [
        ([1, 2], "is a map"),
        ({"actions": [0.0] * 7}, "no numeric 'actions'"),
        ({"actions": np.zeros((5, 6))}, r"needs \(H, 7\)"),
        ({"actions": np.full((5, 7), np.nan)}, "NaN"),
    ]:
        with pytest.raises(RemotePolicyError, match=reason):
            actions_from_reply(reply, 7)
    assert reply_confidence({"confidence": 0.25}) == 0.25
    assert reply_confidence({"confidence": 1.5}) is None and reply_confidence({"confidence": True}) is None
    assert reply_confidence({}) is None
