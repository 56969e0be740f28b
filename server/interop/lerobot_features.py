"""How an episode's ticks are named as LeRobot features, both ways (export and import).

LeRobot's conventions (``lerobot.utils.constants``): ``action`` is what a policy learns to output
(here the episode's ``training_target``), ``observation.state`` one low-dimensional vector (here
the episode's 1-D observation keys, sorted, concatenated; each dimension named ``key[i]`` so an
import splits it back), and ``observation.images.<camera>`` each camera (the project's
``<camera>_image`` keys). The per-tick BlenDAgger fields are extra features under
``blendagger.*`` (one name per ``TickRecord`` field; S, M, alpha, alpha_target and intervening are
per DoF group, named by the episode's group names). Floats are float32, LeRobot's dtype
(``LeRobotDataset.__getitem__`` returns float32 whatever was stored).

Episode-level provenance is kept in LeRobot's episode table (``meta/episodes/*.parquet``, read
back as ``LeRobotDataset.meta.episodes``) under ``blendagger/<key>`` columns: the source, the
episode id, the arbitration mode, and the round, method and participant under the keys of
``server.core.episode_metadata``; the whole header metadata as JSON beside them.
"""

from __future__ import annotations

from typing import Final

from policy_worker.lerobot_runtime import split_state_names, state_names
from server.core.episode_metadata import METHOD, PARTICIPANT, ROUND

__all__ = ["split_state_names", "state_names"]  # the names' one definition is the worker's (it maps them too)

ACTION: Final = "action"
STATE: Final = "observation.state"
ENV_STATE: Final = "observation.environment_state"
IMAGES_PREFIX: Final = "observation.images."
IMAGE_SUFFIX: Final = "_image"  # the project's camera observation keys: <camera>_image
PREFIX: Final = "blendagger."

# TickRecord fields exported per tick, by their LeRobot feature name.
ACTION_FIELDS: Final = ("human_action", "policy_action", "blended_action", "executed_action")
GROUP_FIELDS: Final = ("similarity", "magnitude", "alpha_target", "alpha", "intervening")
FLAG_FIELDS: Final = ("human_present", "policy_available", "holding")
SCALAR_FIELDS: Final = ("confidence",)
TIME_FIELD: Final = "time_s"  # seconds since the episode's first tick (t_monotonic_s - t_0)

# Episode-level columns of LeRobot's episode table.
EPISODE_PREFIX: Final = "blendagger/"
EPISODE_ID: Final = f"{EPISODE_PREFIX}episode_id"
EPISODE_SOURCE: Final = f"{EPISODE_PREFIX}source"
EPISODE_MODE: Final = f"{EPISODE_PREFIX}mode"
EPISODE_ROUND: Final = f"{EPISODE_PREFIX}{ROUND}"  # -1: the episode had no round
EPISODE_METHOD: Final = f"{EPISODE_PREFIX}{METHOD}"  # "": none
EPISODE_PARTICIPANT: Final = f"{EPISODE_PREFIX}{PARTICIPANT}"  # "": none
EPISODE_METADATA_JSON: Final = f"{EPISODE_PREFIX}metadata_json"
NO_ROUND: Final = -1


def feature(name: str) -> str:
    """The LeRobot feature name of a per-tick BlenDAgger field."""
    return f"{PREFIX}{name}"


def camera_feature(observation_key: str) -> str:
    """``agentview_image`` -> ``observation.images.agentview``."""
    camera = observation_key.removesuffix(IMAGE_SUFFIX) or observation_key
    return f"{IMAGES_PREFIX}{camera}"


def camera_key(feature_name: str) -> str:
    """``observation.images.agentview`` -> ``agentview_image``."""
    return f"{feature_name.removeprefix(IMAGES_PREFIX)}{IMAGE_SUFFIX}"


def action_names(action_dim: int) -> list[str]:
    """The project's action layout (``server.core.arbitration.DofGroups``) when 7-D."""
    if action_dim == 7:
        return ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
    return [f"a{i}" for i in range(action_dim)]
