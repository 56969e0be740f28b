"""MuJoCo simulation adapter on robosuite 1.5 environments (OSC pose delta control).

Action mapping: the normalised command ``[x, y, z, roll, pitch, yaw, gripper]`` is passed to
robosuite's ``OSC_POSE`` controller (``input_type="delta"``, ``input_ref_frame="base"``) as
its [-1, 1] input; 1.0 asks for a goal ``output_max`` (0.05 m, 0.5 rad by default) away from
the current pose each control step. With the default gains (kp = 150, critically damped) at
30 Hz the end effector then settles at about **0.25 m/s** per 1.0 of translation and **1.5
rad/s** per 1.0 of rotation (measured in free space on the Panda; ``AdapterSpec.scaling``
reports these figures). Rotation is an axis-angle rate in the robot base frame (aligned with
the world in every project task). Gripper: -1 open, +1 closed (robosuite's convention).

Seeding: ``reset(seed)`` reseeds, in place, every random generator the environment and its
placement samplers share, so object and robot start poses (joint noise) are a function of the
seed alone. Importing this module does not import robosuite; ``connect()`` does.
``hold()`` runs one control step with zero motion and the gripper kept, so simulated time
advances as it does on a real robot that holds.
"""

from __future__ import annotations

import json
import logging
import os
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robot_adapters.base import (
    ActionScaling,
    AdapterFault,
    AdapterSpec,
    Array,
    NotConnected,
    RobotAdapter,
    SentCommand,
    SimulatorModel,
    TaskProgress,
)
from robot_adapters.safety import GRIPPER_INDEX, SafetyLimits, clamp_command, hold_action
from robot_adapters.tasks import TaskDef, task_def

LOW_DIM_KEYS = (
    "robot0_eef_pos",
    "robot0_eef_quat",
    "robot0_gripper_qpos",
    "robot0_joint_pos",
    "object-state",
)
MEASURED_LINEAR_M_S = 0.25  # steady-state speed per 1.0 with the default OSC gains at 30 Hz
MEASURED_ANGULAR_RAD_S = 1.5
DEFAULT_OUTPUT_MAX = (0.05, 0.05, 0.05, 0.5, 0.5, 0.5)


@dataclass(frozen=True)
class MujocoConfig:
    """Configuration of :class:`MujocoAdapter`.

    ``task`` is a project task (``lift``, ``pick_place_can``, ``door``, ``cupboard_stowing``)
    or any registered robosuite environment name. ``env_kwargs`` are passed to
    ``robosuite.make`` on top of the task's defaults.
    """

    task: str = "lift"
    """Project task (lift, pick_place_can, door, cupboard_stowing) or robosuite environment."""
    robots: str = "Panda"  # any robosuite robot name, e.g. "XArm7"
    control_rate_hz: float = 30.0
    """robosuite's control frequency; must match the loop's rate [Hz]."""
    horizon_steps: int | None = None  # None: the task's default
    cameras: tuple[str, ...] = ()  # e.g. ("agentview", "robot0_eye_in_hand"); () = no rendering
    camera_height_px: int = 84
    """Height of rendered camera images [px]."""
    camera_width_px: int = 84
    """Width of rendered camera images [px]."""
    joint_noise_rad: float = 0.02  # uniform noise on the robot's start joint angles
    max_axis: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    """Per-axis bound of a normalised command (x, y, z, roll, pitch, yaw)."""
    workspace_min_m: tuple[float, float, float] | None = None  # None: the task's box
    workspace_max_m: tuple[float, float, float] | None = None
    """Upper corner of the end effector's box (None: the task's) [m]."""
    observation_keys: tuple[str, ...] = LOW_DIM_KEYS
    """Observation keys the adapter reports."""
    seed: int = 0  # seed of the first reset without a seed, and of the model's sizes
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """More keyword arguments for robosuite.make (station file only)."""

    def __post_init__(self) -> None:
        if self.control_rate_hz <= 0:
            raise ValueError("control_rate_hz must be positive")
        if self.horizon_steps is not None and self.horizon_steps < 1:
            raise ValueError("horizon_steps must be >= 1")
        if min(self.camera_height_px, self.camera_width_px) < 8:
            raise ValueError("camera sizes must be at least 8 px")
        if self.joint_noise_rad < 0:
            raise ValueError("joint_noise_rad must be >= 0")
        if len(self.max_axis) != 6:
            raise ValueError("max_axis needs 6 values")
        if not self.observation_keys:
            raise ValueError("observation_keys must not be empty")


def _drop_unused_part_warning(record: logging.LogRecord) -> bool:
    return "does not have this component" not in record.getMessage()


def _quiet_robosuite() -> None:
    """robosuite warns once per unused controller part (legs, head, base...) of a fixed-base arm
    at every ``make``; the warnings say nothing about our setup and drown the service's output."""
    logger = logging.getLogger("robosuite_logs")
    if _drop_unused_part_warning not in logger.filters:
        logger.addFilter(_drop_unused_part_warning)


class MujocoAdapter(RobotAdapter):
    """A robosuite environment behind the adapter interface. One control step per ``command``."""

    def __init__(self, config: MujocoConfig | None = None) -> None:
        self.config = config or MujocoConfig()
        self.task: TaskDef | None = None
        self.env: Any = None  # the robosuite environment, once connected
        self._lock = threading.RLock()
        self._obs: dict[str, Any] = {}
        self._spec: AdapterSpec | None = None
        self._limits: SafetyLimits | None = None
        self._highest = 0
        self._success = False
        self._gripper = -1.0
        self._estopped = False
        self.steps = 0
        self.seed: int | None = None
        self.last_sent: SentCommand | None = None

    # ------------------------------------------------------------------ interface

    @property
    def spec(self) -> AdapterSpec:
        if self._spec is None:
            raise NotConnected("MujocoAdapter.spec is known after connect()")
        return self._spec

    def connect(self) -> None:
        with self._lock:
            if self.env is not None:
                return
            if self.config.cameras:
                os.environ.setdefault("MUJOCO_GL", "egl")
            self.task = task_def(self.config.task)
            _quiet_robosuite()
            self.env = _make_env(self.config, self.task)
            lo = self.config.workspace_min_m or self.task.workspace_min_m
            hi = self.config.workspace_max_m or self.task.workspace_max_m
            self._limits = SafetyLimits(
                max_axis=self.config.max_axis,
                workspace_min_m=lo,
                workspace_max_m=hi,
                step_m=MEASURED_LINEAR_M_S / self.config.control_rate_hz,
            )
            obs = self.reset(self.config.seed)
            self._spec = AdapterSpec(
                name=f"mujoco:{self.task.name}:{self.config.robots}",
                scaling=ActionScaling(
                    MEASURED_LINEAR_M_S, MEASURED_ANGULAR_RAD_S, self.config.control_rate_hz
                ),
                observation_shapes={k: tuple(np.shape(v)) for k, v in obs.items()},
                joint_position_key="robot0_joint_pos",
                ee_position_key="robot0_eef_pos",
                n_subtasks=self.task.n_subtasks,
            )

    def reset(self, seed: int | None = None) -> dict[str, Array]:
        with self._lock:
            env = self._require_env()
            self.seed = seed
            if seed is not None:
                _reseed(env, seed)
            self._obs = env.reset()
            self._highest = 0
            self._success = False
            self._gripper = -1.0
            self._estopped = False
            self.steps = 0
            self._update_progress()
            return self._observation()

    def observe(self) -> dict[str, Array]:
        with self._lock:
            self._require_env()
            return self._observation()

    def command(self, action: Array) -> SentCommand:
        with self._lock:
            self._require_env()
            if self._estopped:
                raise AdapterFault("emergency stop is active; reset() to continue")
            assert self._limits is not None
            pos = np.asarray(self._obs["robot0_eef_pos"], dtype=np.float64)
            sent = clamp_command(action, self._limits, pos, hold_gripper=self._gripper)
            self._step(sent.action)
            self.last_sent = sent
            return sent

    def hold(self) -> None:
        with self._lock:
            if self.env is not None:
                self._step(hold_action(self._gripper))

    def emergency_stop(self) -> None:
        with self._lock:
            self._estopped = True
            if self.env is not None:
                self._step(hold_action(self._gripper))

    def progress(self) -> TaskProgress:
        with self._lock:
            return TaskProgress(success=self._success, highest_subtask=self._highest)

    def close(self) -> None:
        with self._lock:
            if self.env is not None:
                self.env.close()
                self.env = None

    # ------------------------------------------------------------------ simulator access

    @property
    def mj_model(self) -> Any:
        """The raw ``mujoco.MjModel`` (for viewers such as viser); changes at hard resets only."""
        return self._require_env().sim.model._model

    @property
    def mj_data(self) -> Any:
        """The raw ``mujoco.MjData``; read it under ``adapter.lock`` for a consistent frame."""
        return self._require_env().sim.data._data

    @property
    def lock(self) -> threading.RLock:
        return self._lock

    def simulator_model(self) -> SimulatorModel:
        """robosuite's environment name, version and JSON make-kwargs, and the loaded MJCF.

        The kwargs leave out what a replaying tool sets itself (renderers, camera observations)
        and the project's placement sampler (an object; robosuite's default one replaces it).
        """
        import robosuite

        with self._lock:
            env = self._require_env()
            assert self.task is not None
            kwargs = {
                key: value
                for key, value in _make_kwargs(self.config, self.task).items()
                if key not in _REPLAYER_KWARGS and _is_json(value)
            }
            state_dim = int(env.sim.get_state().flatten().shape[0])
            return SimulatorModel(
                self.task.env_name, robosuite.__version__, kwargs, env.sim.model.get_xml(), state_dim
            )

    def simulator_state(self) -> Array:
        """robosuite's ``sim.get_state().flatten()``: [time, qpos, qvel] (what robomimic stores)."""
        with self._lock:
            return np.asarray(self._require_env().sim.get_state().flatten(), dtype=np.float64)

    @property
    def horizon_steps(self) -> int:
        assert self.task is not None
        return self.config.horizon_steps or self.task.horizon_steps

    def current_stage(self) -> int:
        """The subtask reached at this instant (not latched)."""
        assert self.task is not None
        return self.task.stage(self._require_env())

    def render(self, camera: str, height_px: int = 240, width_px: int = 320) -> Array:
        """(H, W, 3) uint8 image from ``camera`` (needs offscreen rendering, i.e. ``cameras``)."""
        env = self._require_env()
        image = env.sim.render(camera_name=camera, height=height_px, width=width_px)
        return np.asarray(image[::-1], dtype=np.uint8)

    # ------------------------------------------------------------------ internals

    def _require_env(self) -> Any:
        if self.env is None:
            raise NotConnected("MujocoAdapter: call connect() first")
        return self.env

    def _step(self, action: Array) -> None:
        env = self._require_env()
        self._gripper = float(action[GRIPPER_INDEX])
        robot_action = np.zeros(env.action_dim)
        robot_action[: min(7, env.action_dim)] = action[: min(7, env.action_dim)]
        self._obs, _reward, _done, _info = env.step(robot_action)
        self.steps += 1
        self._update_progress()

    def _update_progress(self) -> None:
        assert self.task is not None
        stage = self.task.stage(self.env)
        self._highest = max(self._highest, stage)
        self._success = self._success or stage >= self.task.n_subtasks

    def _observation(self) -> dict[str, Array]:
        out: dict[str, Array] = {}
        for key in self.config.observation_keys:
            if key not in self._obs:
                valid = ", ".join(sorted(self._obs))
                raise ValueError(f"observation key {key!r} not provided; valid: {valid}")
            out[key] = np.array(self._obs[key], dtype=np.float64, copy=True)
        for camera in self.config.cameras:
            out[f"{camera}_image"] = np.array(self._obs[f"{camera}_image"][::-1], dtype=np.uint8)
        return out


_REPLAYER_KWARGS = frozenset(
    {"has_renderer", "has_offscreen_renderer", "use_camera_obs", "placement_initializer"}
)


def _is_json(value: Any) -> bool:
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError):
        return False
    return True


def _make_env(config: MujocoConfig, task: TaskDef) -> Any:
    import robosuite

    import robot_adapters.cupboard_env  # noqa: F401 - registers CupboardStowing

    return robosuite.make(task.env_name, **_make_kwargs(config, task))


def _make_kwargs(config: MujocoConfig, task: TaskDef) -> dict[str, Any]:
    """The keyword arguments of ``robosuite.make(task.env_name, ...)``."""
    from robosuite.controllers import load_composite_controller_config

    kwargs: dict[str, Any] = {**task.env_kwargs, **config.env_kwargs}
    placement = kwargs.pop("placement", None)
    controller = load_composite_controller_config(controller="BASIC", robot=config.robots)
    use_cameras = bool(config.cameras)
    make_kwargs: dict[str, Any] = {
        "robots": config.robots,
        "controller_configs": controller,
        "has_renderer": False,
        "has_offscreen_renderer": use_cameras,
        "use_camera_obs": use_cameras,
        "control_freq": config.control_rate_hz,
        "horizon": config.horizon_steps or task.horizon_steps,
        "ignore_done": True,
        "hard_reset": False,
        "initialization_noise": {"magnitude": config.joint_noise_rad, "type": "uniform"},
        "seed": config.seed,
    }
    if use_cameras:
        make_kwargs.update(
            camera_names=list(config.cameras),
            camera_heights=config.camera_height_px,
            camera_widths=config.camera_width_px,
        )
    if placement is not None:
        make_kwargs["placement_initializer"] = _uniform_sampler(placement, config.seed)
    make_kwargs.update(kwargs)
    return make_kwargs


def _uniform_sampler(placement: dict[str, Any], seed: int) -> Any:
    from robosuite.utils.placement_samplers import UniformRandomSampler

    return UniformRandomSampler(
        name="ObjectSampler",
        x_range=list(placement["x_range"]),
        y_range=list(placement["y_range"]),
        rotation=placement.get("yaw_range"),
        rotation_axis="z",
        ensure_object_boundary_in_range=False,
        ensure_valid_placement=True,
        reference_pos=np.array(placement.get("reference_pos", (0.0, 0.0, 0.8))),
        z_offset=0.01,
        rng=np.random.default_rng(seed),
    )


def _reseed(env: Any, seed: int) -> None:
    """Reseed in place every generator the env and its samplers hold (they share objects)."""
    generators = [env.rng]
    sampler = getattr(env, "placement_initializer", None)
    stack = [sampler] if sampler is not None else []
    while stack:
        item = stack.pop()
        rng = getattr(item, "rng", None)
        if isinstance(rng, np.random.Generator) and all(rng is not g for g in generators):
            generators.append(rng)
        stack.extend(getattr(item, "samplers", {}).values())
    for index, generator in enumerate(generators):
        fresh = np.random.default_rng([seed, index])
        generator.bit_generator.state = fresh.bit_generator.state
