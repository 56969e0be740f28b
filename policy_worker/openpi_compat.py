"""openpi's websocket protocol, and how observations map between a station and an openpi policy.

openpi's protocol (``openpi_client.websocket_client_policy`` 0.1.x and openpi's
``serving/websocket_policy_server.py``), which the worker speaks (``policy_worker.worker``) and
:class:`~policy_worker.openpi_policy.OpenPiPolicy` drives:

1. Handshake: a client with a key sends ``Authorization: Api-Key <key>`` (``server.core.worker_auth``).
2. The server's first frame: a msgpack map of metadata (openpi's is the policy's metadata, often
   ``{}``; this worker sends its ``ServerMetadata``, whose fields are then used).
3. Each request: one binary msgpack map, the observation; numpy arrays in ``msgpack_numpy``'s
   layout (``server.core.msgpack_arrays``: the same bytes, validated on reading). Values may be
   nested maps (openpi's ALOHA ``{"images": {"cam_high": ...}}``) and strings (``"prompt"``).
4. Each reply: a binary msgpack map with ``"actions"`` (H, A) and timing maps (``server_timing``,
   ``policy_timing``). This worker adds ``"confidence"`` (C of its kNN), which openpi clients ignore.
5. An error: the server sends a *text* frame (openpi: the traceback) and closes the connection
   with code 1011 (internal error). openpi's client raises ``RuntimeError`` on a text frame, so
   an error is never taken for actions.

Observation keys, worker side (:func:`policy_observation`): a policy key ``k`` (e.g.
``robot0_eef_pos``) is read from the first of ``k``, ``observation/k`` (openpi's LIBERO and DROID
examples), ``observation.k`` (LeRobot) in the flattened frame, where nested maps are flattened with
``/`` (``{"observation": {"k": ...}}`` is ``observation/k``). If none of the policy's 1-D keys is
given, a state vector ``state``, ``observation/state`` or ``observation.state`` of their total size
is split into them in the policy's order (the order of ``ServerMetadata.observation_shapes``). An
(H, W, 3) image may come channel-first, (3, H, W) (openpi's ALOHA), and as floats in [0, 1]
(converted to uint8 as openpi does). Any other key (``prompt``) is ignored. A value of the key's
shape is one observation (padded to the policy's history as at an episode start); one with a
leading time axis (T, *shape) is a history, oldest first.

Observation keys, station side (:class:`OpenPiLink`): each station key is sent under its own name
unless ``rename`` maps it (``{"agentview_image" = "observation/image"}``); ``state_keys`` are
concatenated, in order, into one float32 vector under ``state_key``; ``prompt`` adds a string;
``images_chw`` sends images channel-first. Keys with ``/`` are flat keys, as openpi's examples use.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from policy_worker.errors import ObservationError, RemotePolicyError

Array = npt.NDArray[Any]
ERROR_CLOSE_CODE: Final = 1011  # websockets CloseCode.INTERNAL_ERROR, as openpi's server closes
ERROR_CLOSE_REASON: Final = "Internal server error. Traceback included in previous frame."
KEY_PREFIXES: Final = ("", "observation/", "observation.")
STATE_KEYS: Final = ("state", "observation/state", "observation.state")
_MAX_DEPTH: Final = 8


def flatten(frame: Mapping[Any, Any], prefix: str = "", depth: int = 0) -> dict[str, Any]:
    """Nested maps to one level, keys joined with ``/``; non-string keys are refused."""
    if depth > _MAX_DEPTH:
        raise ObservationError(f"openpi observation nested deeper than {_MAX_DEPTH} maps")
    out: dict[str, Any] = {}
    for key, value in frame.items():
        if not isinstance(key, str):
            raise ObservationError(f"openpi observation keys must be strings, got {type(key).__name__}")
        name = prefix + key
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "/", depth + 1))
        else:
            out[name] = value
    return out


def _lookup(flat: Mapping[str, Any], key: str) -> Any:
    for prefix in KEY_PREFIXES:
        if prefix + key in flat:
            return flat[prefix + key]
    return None


def _as_image(value: Array, shape: tuple[int, ...], key: str) -> Array:
    """(..., H, W, 3) uint8 from (..., H, W, 3) or (..., 3, H, W), uint8 or floats in [0, 1]."""
    if value.shape[-3:] != shape and value.shape[-3:] == (shape[2], shape[0], shape[1]):
        value = np.moveaxis(value, -3, -1)
    if value.dtype.kind == "f":
        if not (np.isfinite(value).all() and value.min(initial=0.0) >= 0.0 and value.max(initial=0.0) <= 1.0):
            raise ObservationError(f"openpi observation {key!r}: a float image must hold values in [0, 1]")
        value = (255.0 * value).astype(np.uint8)  # openpi's _parse_image does the same
    return value


def _state_split(flat: Mapping[str, Any], low: Mapping[str, tuple[int, ...]]) -> dict[str, Array]:
    """The policy's 1-D keys cut out of one state vector (see the module docstring)."""
    total = sum(s[0] for s in low.values())
    state = next((flat[k] for k in STATE_KEYS if k in flat), None)
    if state is None:
        return {}
    if not isinstance(state, np.ndarray) or state.ndim not in (1, 2) or state.shape[-1] != total:
        raise ObservationError(
            f"openpi state vector must have {total} values ({', '.join(low)}), got "
            f"{getattr(state, 'shape', type(state).__name__)}"
        )
    out: dict[str, Array] = {}
    start = 0
    for key, (size,) in low.items():
        out[key] = state[..., start : start + size]
        start += size
    return out


def policy_observation(frame: Mapping[Any, Any], shapes: Mapping[str, tuple[int, ...]]) -> dict[str, Array]:
    """An openpi observation map -> ``{key: (T, *shape)}`` for the policy's keys (``ObservationError``)."""
    flat = flatten(frame)
    low = {k: s for k, s in shapes.items() if len(s) == 1}
    given = {k: _lookup(flat, k) for k in shapes}
    if low and all(given[k] is None for k in low):
        given.update(_state_split(flat, low))
    out: dict[str, Array] = {}
    for key, shape in shapes.items():
        value = given[key]
        if value is None:
            names = " or ".join(repr(p + key) for p in KEY_PREFIXES)
            raise ObservationError(f"openpi observation lacks {names}; the policy needs {sorted(shapes)}")
        if not isinstance(value, np.ndarray) or value.dtype.kind not in "fiub":
            raise ObservationError(f"openpi observation {key!r} must be a numeric array of shape {shape}")
        if len(shape) == 3:
            value = _as_image(value, shape, key)
        if value.shape == shape:
            value = value[None]
        if value.ndim != len(shape) + 1 or value.shape[1:] != shape or value.shape[0] < 1:
            raise ObservationError(
                f"openpi observation {key!r} has shape {value.shape}; expected {shape} or (T, *{shape})"
            )
        out[key] = value
    return out


@dataclass(frozen=True)
class OpenPiLink:
    """How a station's observations become an openpi policy server's (``worker.protocol = "openpi"``)."""

    n_action_steps: int = 8
    """actions executed per chunk before replanning (openpi's replan_steps; this worker's own wins)"""
    obs_history: int = 1
    """observations per request: 1 (openpi), T > 1 sends (T, *shape) histories (this worker's own wins)"""
    rename: dict[str, str] = field(default_factory=dict)
    """station key -> the key the openpi policy reads, e.g. {agentview_image: observation/image}"""
    state_key: str = ""
    """send state_keys concatenated under this key (e.g. observation/state); empty: no state vector"""
    state_keys: tuple[str, ...] = ()
    """the station's 1-D keys that make the state vector, in order"""
    prompt: str = ""
    """the language instruction sent as "prompt" (empty: none)"""
    images_chw: bool = False
    """send (H, W, 3) images channel-first, (3, H, W), as openpi's ALOHA policies take them"""
    send_unmapped: bool = True
    """send the station keys that are neither renamed nor in state_keys under their own names"""

    def __post_init__(self) -> None:
        if self.n_action_steps < 1:
            raise ValueError(f"n_action_steps must be >= 1, got {self.n_action_steps}")
        if self.obs_history < 1:
            raise ValueError(f"obs_history must be >= 1, got {self.obs_history}")
        if self.state_key and not self.state_keys:
            raise ValueError("state_key must come with state_keys (the keys concatenated into it)")
        if self.state_keys and not self.state_key:
            raise ValueError("state_keys must come with a state_key to send them under")
        targets = [*self.rename.values(), *([self.state_key] if self.state_key else [])]
        if any(not isinstance(t, str) or not t for t in targets) or len(set(targets)) != len(targets):
            raise ValueError(
                f"rename targets and state_key must be distinct non-empty strings, got {targets}"
            )

    def to_openpi(self, history: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        """The request for ``history`` (oldest first): its last ``obs_history`` observations."""
        if not history:
            raise ObservationError("an observation history needs at least one step")
        steps = history[-self.obs_history :]
        steps = [steps[0]] * (self.obs_history - len(steps)) + list(steps)  # pad as at an episode start
        out: dict[str, Any] = {}
        keys = list(steps[-1])
        for key in self.state_keys:
            if key not in steps[-1]:
                raise ObservationError(f"state key {key!r} is not observed; observed: {sorted(keys)}")
        for key in keys:
            if key in self.state_keys or (key not in self.rename and not self.send_unmapped):
                continue
            out[self.rename.get(key, key)] = self._stack([self._value(o, key) for o in steps])
        if self.state_key:
            parts = [
                np.concatenate([np.asarray(o[k], np.float32).reshape(-1) for k in self.state_keys])
                for o in steps
            ]
            out[self.state_key] = self._stack(parts)
        if self.prompt:
            out["prompt"] = self.prompt
        return out

    def _value(self, observation: Mapping[str, Any], key: str) -> Array:
        if key not in observation:
            raise ObservationError(f"observation {key!r} missing from a step of the history")
        value = np.asarray(observation[key])
        if self.images_chw and value.ndim == 3 and value.shape[2] == 3:
            value = np.ascontiguousarray(np.moveaxis(value, -1, 0))
        return value

    def _stack(self, values: list[Array]) -> Array:
        return values[0] if self.obs_history == 1 else np.stack(values)


def actions_from_reply(reply: object, action_dim: int) -> Array:
    """The (H, A) float64 ``actions`` of an openpi reply; ``RemotePolicyError`` if there are none."""
    if not isinstance(reply, dict):
        raise RemotePolicyError("protocol_error", f"an openpi reply is a map, got {type(reply).__name__}")
    actions = reply.get("actions")
    if not isinstance(actions, np.ndarray) or actions.dtype.kind not in "fiu":
        raise RemotePolicyError(
            "protocol_error", f"the reply has no numeric 'actions' array: keys {sorted(map(str, reply))}"
        )
    if actions.ndim != 2 or actions.shape[0] < 1 or actions.shape[1] != action_dim:
        raise RemotePolicyError(
            "protocol_error", f"'actions' has shape {actions.shape}; the station needs (H, {action_dim})"
        )
    out = actions.astype(np.float64)
    if not np.isfinite(out).all():
        raise RemotePolicyError("protocol_error", "'actions' holds NaN or infinite values")
    return out


def reply_confidence(reply: Mapping[str, Any]) -> float | None:
    """The ``confidence`` a server (this worker) reports, if it is a number in [0, 1]."""
    value = reply.get("confidence")
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
        return None
    number = float(value)
    return number if 0.0 <= number <= 1.0 else None
