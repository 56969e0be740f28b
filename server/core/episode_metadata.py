"""The episode metadata keys: the one definition every writer and reader of episodes uses.

An episode's header carries a free-form ``metadata`` dict (msgpack-able, validated by
``episode_validation``). The keys below are the ones the product itself writes and reads:
the lab API, the study runner, the simulated experiment, the operator page and the analysis.
Writers build their dict with these names (or with :func:`provenance`), readers look values up
with :func:`read_int` / :func:`read_str`, so a key spelled differently by one writer can no
longer make a reader see ``None`` (the analysis once read ``round`` while the lab API wrote
``round_index``).

Torch- and FastAPI-free, like the rest of ``server.core``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Final

# The round, in the analysis' numbering (``server.analysis.pipeline``): a collection episode
# carries the 1-based fine-tuning round its data is for (round r is collected with round r - 1's
# policy, round 1 with the base policy); an evaluation episode the round of the evaluated
# checkpoint (0 = the base policy). The lab's 0-based ``Round.index`` i is written as i + 1.
ROUND: Final = "round"
# The lineage (a method's chain of rounds) the episode belongs to: its name in a simulated
# experiment, its database id (as a string) in the lab.
LINEAGE: Final = "lineage"
# The arbitration method the episode was collected under ("blendagger", "hg_dagger", ...).
METHOD: Final = "method"
# A pseudonymous participant id in a user study; the operator's label otherwise.
PARTICIPANT: Final = "participant"
# The label of the operator link that drove the episode (what the operator page shows).
OPERATOR: Final = "operator"
# User studies: the study id, the trial set (index in the participant's schedule) and the trial
# within that set.
STUDY: Final = "study"
STUDY_SET: Final = "study_set"
TRIAL: Final = "trial"
STUDY_KIND: Final = "study_kind"  # the trial set's kind: practice_device, practice_teleop, ... trial
POLICY: Final = "study_policy"  # the label of a study set's policy (not "policy": the station's)
# Training provenance of the policy that ran the episode.
TRAINING_SEED: Final = "training_seed"
CHECKPOINT: Final = "checkpoint"
CHECKPOINT_ID: Final = "checkpoint_id"
# The arbitration parameters the station ran the episode with (beta, delta, ema_lambda, deadzone,
# the DoF groups), as ``server.core.arbitration_record`` writes and reads them; replay uses them.
ARBITRATION: Final = "arbitration"
# What the episode's blended actions are used as when training ("blended" or "human").
TRAINING_TARGET: Final = "training_target"
# The lab's database ids, kept so an exported file can be traced back to its rows.
EXPERIMENT: Final = "experiment"
EXPERIMENT_ID: Final = "experiment_id"
ROUND_ID: Final = "round_id"
OPERATOR_SESSION_ID: Final = "operator_session_id"
# Where the episode came from, for the writers that are not the lab or a study.
EXPERT: Final = "expert"  # the scripted expert that recorded a demonstration
ROBOTS: Final = "robots"  # the simulated robot model(s) of a demonstration
SUCCESSFUL_ONLY: Final = "successful_only"  # a demonstration set keeps successful attempts only
ADAPTER: Final = "adapter"  # the robot adapter an evaluation rollout ran on
CHECKPOINT_PATH: Final = "checkpoint_path"  # the evaluated checkpoint's file
OPERATOR_PRESET: Final = "operator_preset"  # the simulated operator's profile
OPERATOR_SEED: Final = "operator_seed"  # the simulated operator's seed
# A simulator episode's environment: {"env_name", "env_version", "env_kwargs"} that rebuild it
# (robosuite.make; robomimic's env_args). Its state column and MJCF are header fields.
SIM_ENV: Final = "sim_env"
# An imported episode's origin: "<format>:<file or dataset>#<episode in it>" (robomimic, LeRobot).
IMPORTED_FROM: Final = "imported_from"

# Keys the lab API wrote before this module existed; readers still understand them so episodes
# recorded then keep their round and participant (see :func:`read_int`).
LEGACY_ALIASES: Final[Mapping[str, tuple[str, ...]]] = {
    ROUND: ("round_index",),
    LINEAGE: ("lineage_id",),
    TRAINING_TARGET: ("lineage_training_target",),
    PARTICIPANT: (OPERATOR,),
    OPERATOR_SESSION_ID: ("operator_session",),
}
# What a legacy alias' integer value needs added to mean the canonical key: the lab wrote its
# 0-based ``Round.index`` as ``round_index``, the canonical round of that data is index + 1.
LEGACY_INT_OFFSETS: Final[Mapping[str, int]] = {"round_index": 1}


def _lookup(metadata: Mapping[str, Any], key: str) -> tuple[Any, str]:
    """(value, the key it was found under); (None, key) when neither the key nor an alias has one."""
    if metadata.get(key) not in (None, ""):
        return metadata[key], key
    for alias in LEGACY_ALIASES.get(key, ()):
        if metadata.get(alias) not in (None, ""):
            return metadata[alias], alias
    return None, key


def read_int(metadata: Mapping[str, Any], key: str) -> int | None:
    """An integer value (a round, a set, a trial), or None when absent or not an integer; a legacy
    alias' value is translated (``round_index`` 0 is round 1)."""
    value, found_under = _lookup(metadata, key)
    offset = LEGACY_INT_OFFSETS.get(found_under, 0)
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value + offset
    if isinstance(value, float) and value.is_integer():
        return int(value) + offset
    if isinstance(value, str) and value.strip().lstrip("-").isdigit():
        return int(value) + offset
    return None


def read_str(metadata: Mapping[str, Any], key: str) -> str | None:
    """A string value (a participant, a method, a lineage), or None when absent or empty."""
    value, _ = _lookup(metadata, key)
    if value is None or isinstance(value, bool):
        return None
    text = str(value)
    return text or None


# The name of the ablation that trains on the human part of blended actions (the experiment's).
HUMAN_ACTION_TARGETS: Final = "human_action_targets"


def method_name(mode: str, training_target: str | None) -> str:
    """The method an arbitration mode and a training target make: the mode, or (target "human")
    ``human_action_targets`` for BlenDAgger and ``MODE+human_action_targets`` otherwise."""
    if training_target != "human":
        return mode
    return HUMAN_ACTION_TARGETS if mode == "blendagger" else f"{mode}+{HUMAN_ACTION_TARGETS}"


def provenance(
    *,
    round_index: int | None = None,
    lineage: str | int | None = None,
    method: str | None = None,
    participant: str | None = None,
    study: str | int | None = None,
    study_set: int | None = None,
    trial: int | None = None,
    more: Mapping[str, Any] | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """The metadata dict for an episode, under the canonical keys; None values are left out.
    ``round_index`` is the round in the analysis' numbering (see :data:`ROUND`); ``more`` (keyed
    by this module's constants) and ``extra`` take further keys."""
    values: dict[str, Any] = {
        ROUND: round_index,
        LINEAGE: None if lineage is None else str(lineage),
        METHOD: method,
        PARTICIPANT: participant,
        STUDY: None if study is None else str(study),
        STUDY_SET: study_set,
        TRIAL: trial,
        **(more or {}),
        **extra,
    }
    return {key: value for key, value in values.items() if value is not None}
