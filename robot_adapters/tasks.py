"""The simulated tasks: which robosuite environment, its randomisation, and its subtasks.

Each :class:`TaskDef` names a robosuite environment, the keyword arguments it is built with,
and a ``stage`` function from the live environment to the subtask reached *now*
(0 = none ... ``n_subtasks`` = all). The adapter latches the highest stage of an episode,
which is what the paper's result bars report. Any other robosuite environment name (for
example one RoboCasa registers) is accepted too: it gets one subtask, its ``_check_success``.

Randomisation follows the paper's table in spirit: object x/y position and yaw ranges per task,
and the robot start pose as uniform joint noise (``MujocoConfig.joint_noise_rad``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

StageFn = Callable[[Any], int]  # robosuite env -> current subtask reached


class UnknownTask(ValueError):
    """A task name that is neither a project task nor a robosuite environment."""


@dataclass(frozen=True)
class TaskDef:
    name: str
    env_name: str  # the robosuite environment class name
    n_subtasks: int
    stage: StageFn
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    subtask_names: tuple[str, ...] = ()
    workspace_min_m: tuple[float, float, float] = (-0.45, -0.45, 0.80)
    workspace_max_m: tuple[float, float, float] = (0.45, 0.45, 1.40)
    horizon_steps: int = 600  # 20 s at 30 Hz


def _grasping(env: Any, obj: Any) -> bool:
    return bool(env._check_grasp(gripper=env.robots[0].gripper, object_geoms=obj))


def _lift_stage(env: Any) -> int:
    if env._check_success():
        return 2
    return 1 if _grasping(env, env.cube) else 0


def _pick_place_stage(env: Any) -> int:
    obj = env.objects[env.object_id]
    if env._check_success():
        return 3
    pos = env.sim.data.body_xpos[env.obj_body_id[obj.name]]
    grasped = _grasping(env, obj)
    if grasped and pos[2] > env.bin1_pos[2] + 0.10:
        return 2
    return 1 if grasped else 0


def _door_stage(env: Any) -> int:
    if env._check_success():
        return 2
    handle = [env.door.naming_prefix + "handle"]
    return 1 if _grasping(env, handle) else 0


def _cupboard_stage(env: Any) -> int:
    return int(env.stage())


def _uniform_sampler_kwargs(x: float, y: float, yaw: tuple[float, float] | None) -> dict[str, Any]:
    return {"x_range": (-x, x), "y_range": (-y, y), "yaw_range": yaw}


TASKS: dict[str, TaskDef] = {
    "lift": TaskDef(
        "lift",
        "Lift",
        n_subtasks=2,
        stage=_lift_stage,
        subtask_names=("grasp", "lift"),
        env_kwargs={"placement": _uniform_sampler_kwargs(0.10, 0.10, (0.0, 2 * np.pi))},
        horizon_steps=300,
    ),
    "pick_place_can": TaskDef(
        "pick_place_can",
        "PickPlaceCan",
        n_subtasks=3,
        stage=_pick_place_stage,
        subtask_names=("grasp", "lift", "place"),
        env_kwargs={},  # robosuite samples the can anywhere in its start bin, yaw in [0, 2 pi)
        workspace_min_m=(-0.25, -0.50, 0.80),
        workspace_max_m=(0.40, 0.55, 1.40),
        horizon_steps=600,
    ),
    "door": TaskDef(
        "door",
        "Door",
        n_subtasks=2,
        stage=_door_stage,
        subtask_names=("grasp_handle", "open"),
        env_kwargs={"use_latch": False},
        workspace_min_m=(-0.45, -0.60, 0.80),
        workspace_max_m=(0.45, 0.60, 1.50),
        horizon_steps=450,
    ),
    "cupboard_stowing": TaskDef(
        "cupboard_stowing",
        "CupboardStowing",
        n_subtasks=3,
        stage=_cupboard_stage,
        subtask_names=("open_door", "stow_object", "close_door"),
        env_kwargs={},
        workspace_min_m=(-0.45, -0.50, 0.80),
        workspace_max_m=(0.45, 0.50, 1.40),
        horizon_steps=1200,
    ),
}

ENV_NAME_TO_TASK: dict[str, str] = {t.env_name: t.name for t in TASKS.values()}


def _success_stage(env: Any) -> int:
    return 1 if env._check_success() else 0


def task_def(name: str) -> TaskDef:
    """A project task by name (or robosuite env name), else a generic robosuite environment."""
    if name in TASKS:
        return TASKS[name]
    if name in ENV_NAME_TO_TASK:
        return TASKS[ENV_NAME_TO_TASK[name]]
    from robosuite.environments.base import REGISTERED_ENVS

    import robot_adapters.cupboard_env  # noqa: F401 - registers CupboardStowing

    if name not in REGISTERED_ENVS:
        valid = ", ".join(sorted(TASKS))
        raise UnknownTask(
            f"unknown task {name!r}: use one of {valid} or a registered robosuite environment "
            f"(import the package that registers it first, e.g. robocasa)"
        )
    return TaskDef(name, name, n_subtasks=1, stage=_success_stage)
