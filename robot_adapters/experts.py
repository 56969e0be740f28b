"""Scripted experts from privileged simulator state; they implement ``server.core.policy.Policy``.

Each expert is a small phase machine over the live robosuite state (object poses, joint
angles). Phases advance on state conditions, never on how often ``infer`` is called, except
for short settle counts while the gripper closes or opens. ``act()`` returns the expert's
action for the current state (the simulated operator uses it as its plan); ``infer`` wraps
it as a one-step chunk with confidence 1. ``robot_adapters.expert_registry.make_expert`` picks one
by task.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from robot_adapters.rotations import matrix_to_axis_angle, nearest_yaw, rot_z, yaw_of_matrix
from server.core.policy import ActionChunk, Observation, Policy, PolicySpec

Array = npt.NDArray[Any]
R_DOWN = np.diag([1.0, -1.0, -1.0])  # gripper pointing down; the fingers close along the site's x
NEUTRAL_YAW = np.pi / 2  # Panda's start wrist: Rz(NEUTRAL_YAW) @ R_DOWN (fingers along world y)


class ExpertError(ValueError):
    """No expert for this task / adapter."""


@dataclass(frozen=True)
class ServoGains:
    position_per_m: float = 10.0  # normalised command per metre of error
    rotation_per_rad: float = 1.5
    max_linear: float = 1.0  # cap on the translation command's norm


def servo(
    pos: Array,
    rot: Array,
    target_pos: Array,
    target_rot: Array,
    gripper: float,
    gains: ServoGains = ServoGains(),
) -> Array:
    """(7,) action driving the end effector at ``pos``/``rot`` towards the target pose."""
    action = np.zeros(7)
    lin = (np.asarray(target_pos) - pos) * gains.position_per_m
    norm = float(np.linalg.norm(lin))
    if norm > gains.max_linear:
        lin *= gains.max_linear / norm
    action[:3] = lin
    action[3:6] = np.clip(
        matrix_to_axis_angle(np.asarray(target_rot @ rot.T, dtype=np.float64)) * gains.rotation_per_rad, -1, 1
    )
    action[6] = gripper
    return action


class ScriptedExpert(Policy):
    """Base: reads the adapter's robosuite env; subclasses implement ``_act``."""

    name = "expert"

    def __init__(self, adapter: Any, gains: ServoGains = ServoGains()) -> None:
        self.adapter = adapter
        self.gains = gains
        self.phase = 0
        self.phase_ticks = 0

    @property
    def env(self) -> Any:
        return self.adapter.env

    @property
    def spec(self) -> PolicySpec:
        return PolicySpec(
            action_dim=7,
            horizon=1,
            n_action_steps=1,
            obs_history=1,
            observation_shapes=dict(self.adapter.spec.observation_shapes),
            name=f"scripted_{self.name}",
        )

    def infer(self, history: list[Observation]) -> ActionChunk:
        return ActionChunk(actions=self.act()[None, :], confidence=1.0)

    def confidence(self, observation: Observation) -> float:
        return 1.0

    def reset(self) -> None:
        self.phase = 0
        self.phase_ticks = 0

    def act(self) -> Array:
        """The expert's action for the current simulator state (advances the phase machine)."""
        with self.adapter.lock:
            action = self._act()
        self.phase_ticks += 1
        return np.clip(action, -1.0, 1.0)

    def goto(self, phase: int) -> None:
        if phase != self.phase:
            self.phase = phase
            self.phase_ticks = 0

    # -------------------------------------------------------------- state helpers

    def eef(self) -> tuple[Array, Array]:
        env = self.env
        site = env.robots[0].eef_site_id["right"]
        pos = np.array(env.sim.data.site_xpos[site])
        rot = np.array(env.sim.data.site_xmat[site]).reshape(3, 3)
        return pos, rot

    def body_pose(self, body_id: int) -> tuple[Array, Array]:
        data = self.env.sim.data
        return np.array(data.body_xpos[body_id]), np.array(data.body_xmat[body_id]).reshape(3, 3)

    def finger_width(self) -> float:
        qpos = self.adapter.observe()["robot0_gripper_qpos"]
        return float(abs(qpos[0]) + abs(qpos[1]))

    def move(
        self, target_pos: Array, target_rot: Array, gripper: float, gains: ServoGains | None = None
    ) -> Array:
        pos, rot = self.eef()
        return servo(pos, rot, target_pos, target_rot, gripper, gains or self.gains)

    def near(self, target_pos: Array, tol_m: float) -> bool:
        return bool(np.linalg.norm(self.eef()[0] - target_pos) < tol_m)

    @abc.abstractmethod
    def _act(self) -> Array: ...


class PickExpert(ScriptedExpert):
    """Shared grasp-from-above phases: above, descend, close, then ``_carry``."""

    hover_m = 0.10
    grasp_offset_m = 0.0  # grasp point above the object's centre
    yaw_period = np.pi / 2

    @abc.abstractmethod
    def object_pose(self) -> tuple[Array, Array]: ...

    @abc.abstractmethod
    def _carry(self) -> Array:
        """Phases from 3 on, with the object in hand."""

    def grasp_rot(self) -> Array:
        _obj_pos, obj_rot = self.object_pose()
        current = yaw_of_matrix(self.eef()[1] @ R_DOWN.T)
        yaw = nearest_yaw(yaw_of_matrix(obj_rot), current, self.yaw_period)
        yaw = nearest_yaw(yaw, 0.0, self.yaw_period)  # stay near the neutral wrist angle
        return np.asarray(rot_z(yaw) @ R_DOWN, dtype=np.float64)

    def _act(self) -> Array:
        obj, _ = self.object_pose()
        grasp = obj + np.array([0.0, 0.0, self.grasp_offset_m])
        if self.phase == 0:  # above the object, open
            target = grasp + np.array([0.0, 0.0, self.hover_m])
            if self.near(target, 0.015) and self.phase_ticks > 5:
                self.goto(1)
            return self.move(target, self.grasp_rot(), -1.0)
        if self.phase == 1:  # descend
            if self.near(grasp, 0.008) or self.phase_ticks > 90:
                self.goto(2)
            return self.move(grasp, self.grasp_rot(), -1.0)
        if self.phase == 2:  # close
            if self.phase_ticks > 12:
                self.goto(3)
            return self.move(grasp, self.grasp_rot(), 1.0)
        if self.phase >= 3 and not self.holding() and self.phase_ticks > 10 and self.regrasp_allowed():
            self.goto(0)  # dropped it: start over
            return self.move(grasp + np.array([0, 0, self.hover_m]), self.grasp_rot(), -1.0)
        return self._carry()

    def holding(self) -> bool:
        return self.finger_width() > 0.01

    def regrasp_allowed(self) -> bool:
        return True


class LiftExpert(PickExpert):
    name = "lift"
    hover_m = 0.08

    def object_pose(self) -> tuple[Array, Array]:
        return self.body_pose(self.env.cube_body_id)

    def _carry(self) -> Array:
        pos, rot = self.eef()
        target = pos.copy()
        target[:2] = self.object_pose()[0][:2]
        target[2] = self.env.model.mujoco_arena.table_offset[2] + 0.20
        return self.move(target, rot, 1.0)


class PickPlaceExpert(PickExpert):
    name = "pick_place"
    hover_m = 0.12
    yaw_period = np.pi  # a can is round: keep the wrist where it is

    def object_pose(self) -> tuple[Array, Array]:
        env = self.env
        obj = env.objects[env.object_id]
        return self.body_pose(env.obj_body_id[obj.name])

    def grasp_rot(self) -> Array:
        return R_DOWN

    def regrasp_allowed(self) -> bool:
        return self.phase < 5  # after release the fingers are open on purpose

    def _carry(self) -> Array:
        env = self.env
        # The can's quadrant is the far corner, at the edge of the Panda's reach: aim for the
        # part of the quadrant nearest the bin centre.
        quadrant = np.array(env.target_bin_placements[env.object_id])
        goal = quadrant + 0.45 * (np.asarray(env.bin2_pos) - quadrant)
        carry_z = env.bin2_pos[2] + 0.20
        pos, _ = self.eef()
        if self.phase == 3:  # lift
            target = np.array([pos[0], pos[1], carry_z])
            if pos[2] > carry_z - 0.03:
                self.goto(4)
            return self.move(target, R_DOWN, 1.0)
        if self.phase == 4:  # over the goal bin
            target = np.array([goal[0], goal[1], carry_z])
            if self.near(target, 0.02):
                self.goto(5)
            return self.move(target, R_DOWN, 1.0)
        target = np.array([goal[0], goal[1], env.bin2_pos[2] + 0.13])
        if self.phase == 5:  # lower a little, then release
            if self.near(target, 0.02):
                self.goto(6)
            return self.move(target, R_DOWN, 1.0)
        return self.move(target + np.array([0, 0, 0.05]), R_DOWN, -1.0)


class DoorExpert(ScriptedExpert):
    """Grasp the fixed handle from above, then pull it round the hinge."""

    name = "door"
    open_rad = 0.38

    def _handle(self) -> tuple[Array, Array]:
        env = self.env
        site = env.door_handle_site_id
        pos = np.array(env.sim.data.site_xpos[site])
        rot = np.array(env.sim.data.site_xmat[site]).reshape(3, 3)
        return pos, rot

    def _grasp_rot(self) -> Array:
        _, handle_rot = self._handle()
        normal = handle_rot[:, 1]  # the handle sticks out of the door along its frame's y
        # The fingers close along the site's x: across the normal, i.e. along the handle bar,
        # so the wide hand stays parallel to the door instead of reaching into it.
        yaw = np.arctan2(normal[1], normal[0]) + np.pi / 2
        return np.asarray(rot_z(nearest_yaw(yaw, 0.0, np.pi)) @ R_DOWN, dtype=np.float64)

    def _act(self) -> Array:
        env = self.env
        handle, handle_rot = self._handle()
        grasp = handle - handle_rot[:, 0] * 0.04  # towards the handle's middle
        hinge_q = float(env.sim.data.qpos[env.hinge_qpos_addr])
        if self.phase == 0:
            target = grasp + np.array([0, 0, 0.08])
            if self.near(target, 0.015) and self.phase_ticks > 5:
                self.goto(1)
            return self.move(target, self._grasp_rot(), -1.0)
        if self.phase == 1:
            if self.near(grasp, 0.008) or self.phase_ticks > 90:
                self.goto(2)
            return self.move(grasp, self._grasp_rot(), -1.0)
        if self.phase == 2:
            if self.phase_ticks > 12:
                self.goto(3)
            return self.move(grasp, self._grasp_rot(), 1.0)
        # Pull along the arc: lead the handle in its direction of motion.
        jid = env.sim.model.joint_name2id(env.door.hinge_joint)
        anchor = np.array(env.sim.data.xanchor[jid])
        axis = np.array(env.sim.data.xaxis[jid])
        radius = grasp - anchor
        radius[2] = 0.0
        tangent = np.cross(axis, radius)
        tangent /= max(np.linalg.norm(tangent), 1e-9)
        target = grasp + tangent * 0.06
        if hinge_q > self.open_rad:
            return self.move(self.eef()[0], self._grasp_rot(), -1.0)
        return self.move(target, self._grasp_rot(), 1.0)
