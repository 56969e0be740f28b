"""``CupboardStowing``: the project's long-horizon robosuite task (three subtasks).

A cupboard stands on the table with a hinged door closed over its opening; a can stands
beside it. The robot must (1) open the door, (2) put the can inside and (3) close the door.
Importing this module registers the environment with robosuite (it imports robosuite).

Geometry (cupboard frame: origin at the centre of its footprint on the table, +x pointing
away from the robot, opening on the -x face): interior ``DEPTH_M x WIDTH_M x HEIGHT_M``; the
door hinges about a vertical axis at the front +y edge and opens by turning its free edge
towards the robot (hinge angle 0 = closed, positive = open). An open-topped hook handle on the
door's outer face, near the free edge, lets a gripper pull the door open.

Randomisation, after the paper's table for Cupboard Stowing: can x/y +-11 cm and yaw in
[0, 2 pi); cupboard yaw in [0, 0.45] rad about its own centre (the paper: +-pi/6, see below).
The can's square is centred at (-0.06, -0.22) on the table, 2 cm nearer the robot and 2 cm
further from the cupboard than it was: from its old far corner (next to the cupboard's front
-y corner) the Panda's forearm (link 5) came down on the cupboard roof while reaching for the
can, so that grasp was out of the arm's collision-free reach. The range itself is unchanged.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.objects import CylinderObject, MujocoXMLObject
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.observables import Observable, sensor
from robosuite.utils.placement_samplers import UniformRandomSampler
from robosuite.utils.transform_utils import convert_quat

DEPTH_M = 0.18
WIDTH_M = 0.24
HEIGHT_M = 0.36
WALL_M = 0.012
HANDLE_STANDOFF_M = 0.12  # the hand and wrist stay clear of the door face
HANDLE_FROM_EDGE_M = 0.03
HANDLE_BOTTOM_M = 0.07  # above the cupboard floor
HANDLE_TOP_M = 0.19
DOOR_OPEN_RAD = 1.2  # subtask 1 once the door is open this far
DOOR_CLOSED_RAD = 0.12  # "closed" below this
DOOR_GAP_M = 0.003  # between the closed door and the carcass, so they never rub
CUPBOARD_POS = (0.10, 0.14, 0.80)
# The paper randomises the cupboard yaw by +-pi/6; the scripted expert copes with [0, 0.45] rad
# only (the door swings out of reach when the cupboard turns away), so that is the default.
CUPBOARD_YAW_RANGE_RAD = (0.0, 0.45)
CAN_CENTRE = (-0.06, -0.22)  # see the module docstring: keeps the arm off the cupboard roof
CAN_RANGE_M = 0.11
CAN_RADIUS_M = 0.022
CAN_HALF_HEIGHT_M = 0.04


def _box(name: str, pos: tuple[float, ...], half: tuple[float, ...], rgba: str) -> str:
    p = " ".join(f"{v:.4f}" for v in pos)
    s = " ".join(f"{v:.4f}" for v in half)
    return f'<geom name="{name}" type="box" pos="{p}" size="{s}" rgba="{rgba}" group="0"/>'


def cupboard_xml() -> str:
    d, w, h, t = DEPTH_M, WIDTH_M, HEIGHT_M, WALL_M
    wood = "0.55 0.38 0.22 1"
    door_wood = "0.45 0.28 0.15 1"
    metal = "0.8 0.8 0.85 1"
    walls = [
        _box("floor", (0, 0, t / 2), (d / 2 + t, w / 2 + t, t / 2), wood),
        _box("roof", (0, 0, 1.5 * t + h), (d / 2 + t, w / 2 + t, t / 2), wood),
        _box("back", (d / 2 + t / 2, 0, t + h / 2), (t / 2, w / 2 + t, h / 2), wood),
        _box("left", (0, -(w / 2 + t / 2), t + h / 2), (d / 2, t / 2, h / 2), wood),
        _box("right", (0, w / 2 + t / 2, t + h / 2), (d / 2, t / 2, h / 2), wood),
    ]
    door_width = w + 2 * t
    handle_y = -door_width + HANDLE_FROM_EDGE_M
    bar_x = -HANDLE_STANDOFF_M
    door = [
        _box(
            "door_panel",
            (t / 2, -door_width / 2, t + h / 2),
            (t / 2, door_width / 2, h / 2 - DOOR_GAP_M),  # clear of the floor and the roof
            door_wood,
        ),
        _box(
            "handle_standoff",
            (bar_x / 2, handle_y, t + HANDLE_BOTTOM_M),
            (abs(bar_x) / 2, 0.008, 0.008),
            metal,
        ),
        f'<geom name="handle_bar" type="capsule" fromto="{bar_x} {handle_y} {t + HANDLE_BOTTOM_M} '
        f'{bar_x} {handle_y} {t + HANDLE_TOP_M}" size="0.007" rgba="{metal}" group="0"/>',
    ]
    hinge = (-d / 2 - t - DOOR_GAP_M, w / 2 + t, 0.0)
    return f"""<mujoco model="cupboard">
  <worldbody>
    <body>
      <body name="object">
        {"".join(walls)}
        <body name="door" pos="{hinge[0]} {hinge[1]} {hinge[2]}">
          <inertial pos="0 {-door_width / 2} {t + h / 2}" mass="0.4" diaginertia="0.004 0.003 0.002"/>
          <joint name="hinge" type="hinge" axis="0 0 -1" pos="0 0 0" range="0 2.2" limited="true"
                 damping="0.4" frictionloss="0.15" armature="0.01"/>
          {"".join(door)}
          <site name="handle" pos="{bar_x} {handle_y} {t + (HANDLE_BOTTOM_M + HANDLE_TOP_M) / 2}"
                size="0.005" rgba="0 0 1 0"/>
        </body>
      </body>
      <site name="bottom_site" pos="0 0 0" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 {h + 2 * t}" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="{d / 2 + t} {w / 2 + t} 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
"""


class CupboardObject(MujocoXMLObject):  # type: ignore[misc]
    """The cupboard with its hinged door (fixed to the table: no free joint)."""

    def __init__(self, name: str) -> None:
        directory = Path(tempfile.mkdtemp(prefix="blendagger_cupboard_"))
        path = directory / "cupboard.xml"
        path.write_text(cupboard_xml())
        super().__init__(str(path), name=name, joints=None, obj_type="all", duplicate_collision_geoms=True)
        self.hinge_joint = self.naming_prefix + "hinge"

    @property
    def important_sites(self) -> dict[str, str]:
        sites: dict[str, str] = super().important_sites
        sites["handle"] = self.naming_prefix + "handle"
        return sites


class CupboardStowing(ManipulationEnv):  # type: ignore[misc]
    """Open the cupboard door, put the can inside, close the door."""

    def __init__(
        self,
        robots: Any,
        table_full_size: tuple[float, float, float] = (0.8, 1.0, 0.05),
        use_object_obs: bool = True,
        cupboard_yaw_range_rad: tuple[float, float] = CUPBOARD_YAW_RANGE_RAD,
        can_range_m: float = CAN_RANGE_M,
        **kwargs: Any,
    ) -> None:
        self.table_full_size = table_full_size
        self.table_offset = np.array((0.0, 0.0, 0.8))
        self.use_object_obs = use_object_obs
        self.cupboard_yaw_range_rad = cupboard_yaw_range_rad
        self.can_range_m = can_range_m
        self.cupboard_yaw = 0.0
        kwargs.pop("placement_initializer", None)
        kwargs.setdefault("reward_shaping", False)
        self.reward_scale = kwargs.pop("reward_scale", 1.0)
        self.reward_shaping = kwargs.pop("reward_shaping")
        super().__init__(robots=robots, **kwargs)

    # ------------------------------------------------------------------ model

    def _load_model(self) -> None:
        super()._load_model()
        xpos = self.robots[0].robot_model.base_xpos_offset["table"](self.table_full_size[0])
        self.robots[0].robot_model.set_base_xpos(xpos)
        arena = TableArena(table_full_size=self.table_full_size, table_offset=self.table_offset)
        arena.set_origin([0, 0, 0])
        self.cupboard = CupboardObject("cupboard")
        self.can = CylinderObject(
            name="can",
            size=[CAN_RADIUS_M, CAN_HALF_HEIGHT_M],
            rgba=[0.2, 0.4, 0.9, 1.0],
            friction=[1.5, 0.01, 0.001],
            density=300,
        )
        self.can_sampler = UniformRandomSampler(
            name="CanSampler",
            mujoco_objects=self.can,
            x_range=[CAN_CENTRE[0] - self.can_range_m, CAN_CENTRE[0] + self.can_range_m],
            y_range=[CAN_CENTRE[1] - self.can_range_m, CAN_CENTRE[1] + self.can_range_m],
            rotation=(0.0, 2 * np.pi),
            rotation_axis="z",
            ensure_object_boundary_in_range=False,
            ensure_valid_placement=True,
            reference_pos=self.table_offset,
            z_offset=0.002,
            rng=self.rng,
        )
        self.placement_initializer = self.can_sampler
        self.model = ManipulationTask(
            mujoco_arena=arena,
            mujoco_robots=[robot.robot_model for robot in self.robots],
            mujoco_objects=[self.cupboard, self.can],
        )

    def _setup_references(self) -> None:
        super()._setup_references()
        model = self.sim.model
        self.cupboard_body_id = model.body_name2id(self.cupboard.root_body)
        self.can_body_id = model.body_name2id(self.can.root_body)
        self.hinge_qpos_addr = model.get_joint_qpos_addr(self.cupboard.hinge_joint)
        self.handle_site_id = model.site_name2id(self.cupboard.important_sites["handle"])

    def _reset_internal(self) -> None:
        super()._reset_internal()
        if self.deterministic_reset:
            return
        yaw = float(self.rng.uniform(*self.cupboard_yaw_range_rad))
        self.cupboard_yaw = yaw
        self.sim.model.body_pos[self.cupboard_body_id] = np.array(CUPBOARD_POS)
        self.sim.model.body_quat[self.cupboard_body_id] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]  # wxyz
        self.sim.data.qpos[self.hinge_qpos_addr] = 0.0
        for pos, quat, obj in self.can_sampler.sample().values():
            self.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([np.array(pos), np.array(quat)]))
        self.sim.forward()

    def _setup_observables(self) -> dict[str, Any]:
        observables: dict[str, Any] = super()._setup_observables()
        if not self.use_object_obs:
            return observables
        modality = "object"

        @sensor(modality=modality)  # type: ignore[untyped-decorator]
        def can_pos(obs_cache: dict[str, Any]) -> npt.NDArray[Any]:
            return np.array(self.sim.data.body_xpos[self.can_body_id])

        @sensor(modality=modality)  # type: ignore[untyped-decorator]
        def can_quat(obs_cache: dict[str, Any]) -> npt.NDArray[Any]:
            quat = convert_quat(np.array(self.sim.data.body_xquat[self.can_body_id]), to="xyzw")
            return np.asarray(quat, dtype=np.float64)

        @sensor(modality=modality)  # type: ignore[untyped-decorator]
        def door_angle(obs_cache: dict[str, Any]) -> npt.NDArray[Any]:
            return np.array([self.door_angle()])

        @sensor(modality=modality)  # type: ignore[untyped-decorator]
        def handle_pos(obs_cache: dict[str, Any]) -> npt.NDArray[Any]:
            return np.array(self.sim.data.site_xpos[self.handle_site_id])

        @sensor(modality=modality)  # type: ignore[untyped-decorator]
        def cupboard_pose(obs_cache: dict[str, Any]) -> npt.NDArray[Any]:
            pos = np.array(self.sim.data.body_xpos[self.cupboard_body_id])
            return np.concatenate([pos, [np.cos(self.cupboard_yaw), np.sin(self.cupboard_yaw)]])

        sensors = [can_pos, can_quat, door_angle, handle_pos, cupboard_pose]
        for s in sensors:
            observables[s.__name__] = Observable(name=s.__name__, sensor=s, sampling_rate=self.control_freq)
        return observables

    # ------------------------------------------------------------------ task state

    def door_angle(self) -> float:
        return float(self.sim.data.qpos[self.hinge_qpos_addr])

    def to_cupboard_frame(self, world: npt.NDArray[Any]) -> npt.NDArray[Any]:
        origin = np.array(self.sim.data.body_xpos[self.cupboard_body_id])
        c, s = np.cos(self.cupboard_yaw), np.sin(self.cupboard_yaw)
        d = np.asarray(world) - origin
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])

    def to_world(self, local: npt.NDArray[Any]) -> npt.NDArray[Any]:
        origin = np.array(self.sim.data.body_xpos[self.cupboard_body_id])
        c, s = np.cos(self.cupboard_yaw), np.sin(self.cupboard_yaw)
        x, y, z = local
        world: npt.NDArray[Any] = origin + np.array([c * x - s * y, s * x + c * y, z])
        return world

    def can_inside(self) -> bool:
        p = self.to_cupboard_frame(np.array(self.sim.data.body_xpos[self.can_body_id]))
        return bool(
            -DEPTH_M / 2 + CAN_RADIUS_M * 0.5 < p[0] < DEPTH_M / 2
            and abs(p[1]) < WIDTH_M / 2
            and WALL_M < p[2] < WALL_M + HEIGHT_M
        )

    def stage(self) -> int:
        """0 none, 1 door open, 2 can inside, 3 can inside and door closed (success)."""
        inside = self.can_inside()
        if inside and self.door_angle() < DOOR_CLOSED_RAD:
            return 3
        if inside:
            return 2
        return 1 if self.door_angle() > DOOR_OPEN_RAD else 0

    def reward(self, action: Any = None) -> float:
        return float(self.reward_scale) * self.stage() / 3.0

    def _check_success(self) -> bool:
        return self.stage() == 3
