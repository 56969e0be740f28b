"""The column layout of an episode's tick blocks: which ``TickRecord`` field is which column.

A block is a msgpack map of column arrays, ``(T, ...)`` each, plus ``observation[key]`` of
``(T, *shape)``; camera keys (format version 2) are JPEG frames beside it
(``server.core.episode_images``). Used by ``server.core.episode_format`` (which re-exports
``COLUMN_NAMES``); ticks are ``TickRecord``\\ s, read by attribute name.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from server.core.episode_images import (
    JPEG_QUALITY,
    decode_image_columns,
    encode_image_columns,
    validate_tick_images,
)
from server.core.episode_validation import EpisodeFormatError

Array = npt.NDArray[Any]

VECTOR_FIELDS: Final = (
    "human_action",
    "policy_action",
    "blended_action",
    "executed_action",
    "training_target",
)
GROUP_FIELDS: Final = ("similarity", "magnitude", "alpha_target", "alpha", "intervening")
SCALAR_FIELDS: Final = (
    "tick",
    "t_monotonic_s",
    "t_wall_s",
    "human_present",
    "policy_available",
    "confidence",
    "holding",
    "overrun",
    "lateness_s",
)
DTYPES: Final[dict[str, type]] = {
    "tick": np.int64,
    "human_present": np.bool_,
    "policy_available": np.bool_,
    "holding": np.bool_,
    "overrun": np.bool_,
    "intervening": np.bool_,
}
COLUMN_NAMES: Final = (*SCALAR_FIELDS, *VECTOR_FIELDS, *GROUP_FIELDS)
# Simulator episodes only (the header's ``sim_state_dim`` > 0): (T, sim_state_dim) float64.
SIM_STATE_COLUMN: Final = "sim_state"
# Optional float columns -> per-tick shape: written by this version, NaN in blocks without them
# (episodes recorded before they existed), so v1/v2 files stay readable.
OPTIONAL_SHAPES: Final[dict[str, tuple[int, ...]]] = {"knn_distance": (), "knn_bounds": (2,)}


def validate_tick(
    tick: Any,
    action_dim: int,
    observation_shapes: Mapping[str, tuple[int, ...]],
    n_groups: int,
    camera_keys: Sequence[str] = (),
    sim_state_dim: int = 0,
) -> None:
    """Raise :class:`EpisodeFormatError` unless ``tick`` fits the header's dimensions."""
    _validate_sim_state(tick, sim_state_dim)
    a, g = action_dim, n_groups
    for name in VECTOR_FIELDS:
        value = np.asarray(getattr(tick, name))
        if value.shape != (a,) or not np.isfinite(value).all():
            raise EpisodeFormatError(f"tick {tick.tick}: {name} must be finite with shape ({a},)")
    for name in GROUP_FIELDS:
        if np.asarray(getattr(tick, name)).shape != (g,):
            raise EpisodeFormatError(f"tick {tick.tick}: {name} must have shape ({g},)")
    if set(tick.observation) != set(observation_shapes):
        raise EpisodeFormatError(
            f"tick {tick.tick}: observation keys {sorted(tick.observation)} "
            f"!= header {sorted(observation_shapes)}"
        )
    for key, shape in observation_shapes.items():
        value = np.asarray(tick.observation[key])
        if value.shape != shape or value.dtype.kind not in "biuf":
            raise EpisodeFormatError(
                f"tick {tick.tick}: observation {key!r} must be a number array of shape {shape}, "
                f"got {value.dtype} {value.shape}"
            )
    validate_tick_images(tick, camera_keys, observation_shapes)


def _validate_sim_state(tick: Any, sim_state_dim: int) -> None:
    state = getattr(tick, "sim_state", None)
    if sim_state_dim == 0:
        if state is not None:
            raise EpisodeFormatError(f"tick {tick.tick}: a sim_state, but the header declares none")
        return
    value = None if state is None else np.asarray(state)
    if value is None or value.shape != (sim_state_dim,) or not np.isfinite(value).all():
        got = "none" if value is None else str(value.shape)
        raise EpisodeFormatError(
            f"tick {tick.tick}: sim_state must be finite with shape ({sim_state_dim},), got {got}"
        )


def stack_ticks(
    ticks: Sequence[Any],
    camera_keys: Sequence[str] = (),
    jpeg_quality: int = JPEG_QUALITY,
    sim_state: bool = False,
) -> dict[str, Any]:
    """One block from ``ticks`` (at least one); the ``camera_keys`` frames JPEG-encoded;
    ``sim_state``: the ticks' simulator states as column ``SIM_STATE_COLUMN``."""
    block: dict[str, Any] = {}
    if sim_state:
        block[SIM_STATE_COLUMN] = np.stack([np.asarray(t.sim_state, dtype=np.float64) for t in ticks])
    for name in COLUMN_NAMES:
        dtype = DTYPES.get(name, np.float64)
        block[name] = np.asarray([getattr(t, name) for t in ticks], dtype=dtype)
    for name in OPTIONAL_SHAPES:
        block[name] = np.asarray([getattr(t, name) for t in ticks], dtype=np.float64)
    block["observation"] = {
        key: np.stack([np.asarray(t.observation[key]) for t in ticks])
        for key in ticks[0].observation
        if key not in camera_keys
    }
    if camera_keys:
        block.update(encode_image_columns(ticks, camera_keys, jpeg_quality))
    return block


def concatenate_blocks(
    blocks: list[dict[str, Any]],
    action_dim: int,
    observation_shapes: Mapping[str, tuple[int, ...]],
    n_groups: int,
    camera_keys: Sequence[str] = (),
    decode_images: bool = True,
    sim_state_dim: int = 0,
) -> tuple[dict[str, Array], dict[str, Array], dict[str, Array], dict[str, Array]]:
    """The episode's columns, observations, camera frame indices and frame ages from its blocks
    (empty arrays when there are none). ``decode_images=False`` leaves the camera keys out of
    the observations. ``sim_state_dim`` > 0 adds column ``SIM_STATE_COLUMN`` (T, sim_state_dim)."""
    a, g = action_dim, n_groups
    empty_shape = {name: (0, a) for name in VECTOR_FIELDS} | {name: (0, g) for name in GROUP_FIELDS}
    columns: dict[str, Array] = {}
    for name in COLUMN_NAMES:
        parts = [np.asarray(b[name]) for b in blocks]
        dtype = DTYPES.get(name, np.float64)
        columns[name] = np.concatenate(parts) if parts else np.zeros(empty_shape.get(name, (0,)), dtype)
    for name, shape in OPTIONAL_SHAPES.items():
        parts = [
            np.asarray(b[name], np.float64) if name in b else np.full((len(b["tick"]), *shape), np.nan)
            for b in blocks
        ]
        columns[name] = np.concatenate(parts) if parts else np.zeros((0, *shape))
    if sim_state_dim:
        columns[SIM_STATE_COLUMN] = _sim_states(blocks, sim_state_dim)
    frames, frame_index, ages = decode_image_columns(blocks, camera_keys, observation_shapes, decode_images)
    observation: dict[str, Array] = {}
    for key, shape in observation_shapes.items():
        if key in camera_keys:
            if decode_images:
                observation[key] = frames[key]
            continue
        parts = [np.asarray(b["observation"][key]) for b in blocks]
        observation[key] = np.concatenate(parts) if parts else np.zeros((0, *shape))
    return columns, observation, frame_index, ages


def _sim_states(blocks: list[dict[str, Any]], sim_state_dim: int) -> Array:
    parts = []
    for number, block in enumerate(blocks):
        part = np.asarray(block.get(SIM_STATE_COLUMN, np.zeros((0,))), dtype=np.float64)
        if part.shape != (len(block["tick"]), sim_state_dim):
            raise EpisodeFormatError(
                f"tick block {number}: {SIM_STATE_COLUMN} must have shape "
                f"({len(block['tick'])}, {sim_state_dim}), got {part.shape}"
            )
        parts.append(part)
    return np.concatenate(parts) if parts else np.zeros((0, sim_state_dim))
