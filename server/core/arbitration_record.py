"""The arbitration parameters an episode was recorded with, in its header metadata.

The station writes :func:`arbitration_metadata` of its ``ArbitrationConfig`` under
``episode_metadata.ARBITRATION`` in every header, so that a counterfactual replay
(``server.analysis.replay``) re-runs an episode with the parameters it really ran under instead
of assuming the paper's. :func:`recorded_arbitration` reads them back; episodes recorded before
the key existed give ``None`` (the replay then says it assumed the paper's values).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from server.core.arbitration import ArbitrationConfig, ArbitrationError, DofGroups, TrainingTarget
from server.core.episode_metadata import ARBITRATION


def arbitration_metadata(config: ArbitrationConfig) -> dict[str, Any]:
    """A msgpack-able record of ``config`` (everything the arbitration's output depends on)."""
    groups = config.groups
    return {
        "beta": config.beta,
        "delta": config.delta,
        "ema_lambda": config.ema_lambda,
        "deadzone": config.deadzone,
        "group_names": list(groups.names),
        "group_indices": [list(group) for group in groups.indices],
        "action_dim": groups.action_dim,
        "gripper_index": groups.gripper_index,
        "training_target": config.training_target.value,
    }


def recorded_arbitration(metadata: Mapping[str, Any]) -> ArbitrationConfig | None:
    """The ``ArbitrationConfig`` an episode's header records, or None when it records none.

    Raises ``ArbitrationError`` for a record that is present but malformed (a corrupt header
    must not silently replay under other parameters).
    """
    record = metadata.get(ARBITRATION)
    if record is None:
        return None
    if not isinstance(record, Mapping):
        raise ArbitrationError(f"episode metadata {ARBITRATION!r} must be a map, got {type(record).__name__}")
    try:
        groups = DofGroups(
            names=tuple(str(name) for name in record["group_names"]),
            indices=tuple(tuple(int(i) for i in group) for group in record["group_indices"]),
            action_dim=int(record["action_dim"]),
            gripper_index=None if record["gripper_index"] is None else int(record["gripper_index"]),
        )
        return ArbitrationConfig(
            beta=float(record["beta"]),
            delta=float(record["delta"]),
            ema_lambda=float(record["ema_lambda"]),
            deadzone=float(record["deadzone"]),
            groups=groups,
            training_target=TrainingTarget(record.get("training_target", TrainingTarget.BLENDED.value)),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ArbitrationError(f"episode metadata {ARBITRATION!r} is malformed: {exc!r}") from exc
