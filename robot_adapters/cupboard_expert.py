"""The scripted expert for ``CupboardStowing``: hook the door open, stow the can, push it shut.

All targets are computed in the door's or the cupboard's frame from privileged state and
mapped to the world, so the cupboard's random yaw needs no special case.
"""

from __future__ import annotations

import numpy as np

from robot_adapters import cupboard_env as cb
from robot_adapters.experts import NEUTRAL_YAW, R_DOWN, Array, ScriptedExpert, nearest_yaw
from robot_adapters.rotations import rot_z

_T = cb.WALL_M
_HINGE_LOCAL = np.array([-cb.DEPTH_M / 2 - _T - cb.DOOR_GAP_M, cb.WIDTH_M / 2 + _T, 0.0])  # cupboard frame
_HANDLE_Y = -(cb.WIDTH_M + 2 * _T) + cb.HANDLE_FROM_EDGE_M  # door frame
_HOOK_X = -cb.HANDLE_STANDOFF_M + 0.03  # between the door face and the bar, nearer the bar
_PRE_INSERT_X = -cb.DEPTH_M / 2 - 0.13
_INSERT_X = -0.035  # can centre, cupboard frame: inside, but the wrist stays out
_RELEASE_LIFT_M = 0.0
_OPENED_RAD = 1.5  # about square; further, the wrist meets the door
_CLOSED_RAD = 0.05


class CupboardExpert(ScriptedExpert):
    name = "cupboard_stowing"

    # ------------------------------------------------------------------ frames

    def door_point(self, local: Array, angle: float | None = None) -> Array:
        """World position of a door-frame point with the door at ``angle`` (default: now)."""
        env = self.env
        q = env.door_angle() if angle is None else angle
        c, s = np.cos(-q), np.sin(-q)
        x, y, z = local
        in_cupboard = _HINGE_LOCAL + np.array([c * x - s * y, s * x + c * y, z])
        return np.asarray(env.to_world(in_cupboard))

    def cupboard_point(self, local: Array) -> Array:
        return np.asarray(self.env.to_world(np.asarray(local, dtype=np.float64)))

    def rot(self, yaw: float) -> Array:
        # The fingers are symmetric: of yaw and yaw + pi, take the one nearest the neutral wrist.
        return np.asarray(rot_z(nearest_yaw(yaw, NEUTRAL_YAW, np.pi)) @ R_DOWN, dtype=np.float64)

    # ------------------------------------------------------------------ phases

    def _act(self) -> Array:  # noqa: PLR0911 - one branch per phase
        env = self.env
        q = env.door_angle()
        cup_yaw = float(env.cupboard_yaw)
        pos, _ = self.eef()
        # Fingers (and the wide hand) along the door, turning with it only partly so the wrist
        # (link 6) stays clear of the door face.
        door_rot = self.rot(cup_yaw - 0.6 * q + np.pi / 2)
        hook_low = np.array([_HOOK_X, _HANDLE_Y, _T + cb.HANDLE_BOTTOM_M + 0.045])
        hook_high = np.array([_HOOK_X, _HANDLE_Y, _T + cb.HANDLE_TOP_M + 0.05])
        if self.phase == 0:  # above the hook gap, fingers closed
            target = self.door_point(hook_high)
            if self.near(target, 0.015) and self.phase_ticks > 5:
                self.goto(1)
            return self.move(target, door_rot, 1.0)
        if self.phase == 1:  # down into the gap
            target = self.door_point(hook_low)
            if self.near(target, 0.01) or self.phase_ticks > 60:
                self.goto(2)
            return self.move(target, door_rot, 1.0)
        if self.phase == 2:  # pull round the hinge, leading the door
            if q > _OPENED_RAD or (q > cb.DOOR_OPEN_RAD + 0.1 and self.phase_ticks > 150):
                self.goto(3)
            target = self.door_point(hook_low, min(q + 0.35, 2.2))
            return self.move(target, door_rot, 1.0)
        if self.phase == 3:  # up and out of the hook
            target = self.door_point(hook_high)
            if pos[2] > target[2] - 0.015:
                self.goto(31)
            return self.move(target, door_rot, 1.0)
        over_z = float(self.door_point(np.array([0.0, 0.0, _T + cb.HEIGHT_M + 0.12]))[2])
        if self.phase == 31:  # straight up, above the open door, so the arm never drags it shut
            target = np.array([pos[0], pos[1], over_z])
            if pos[2] > over_z - 0.02:
                self.goto(32)
            return self.move(target, door_rot, 1.0)
        if self.phase == 32:  # across to above the can, high
            can = np.array(self.env.sim.data.body_xpos[self.env.can_body_id])
            target = np.array([can[0], can[1], over_z])
            if self.near(target, 0.03):
                self.goto(4)
            return self.move(target, self.rot(cup_yaw), 1.0)
        return self._stow_and_close(q, cup_yaw, pos)

    def _stow_and_close(self, q: float, cup_yaw: float, pos: Array) -> Array:  # noqa: PLR0911, PLR0912
        env = self.env
        can = np.array(env.sim.data.body_xpos[env.can_body_id])
        grasp = can + np.array([0.0, 0.0, 0.01])
        can_rot = self.rot(cup_yaw + np.pi / 2)  # fingers across the cupboard: none behind the can
        floor_z = float(env.sim.data.body_xpos[env.cupboard_body_id][2]) + _T
        carry_local_z = _T + cb.CAN_HALF_HEIGHT_M + 0.03 + 0.01
        if self.phase == 4:  # above the can, open
            target = grasp + np.array([0, 0, 0.10])
            if self.near(target, 0.015) and self.phase_ticks > 5:
                self.goto(5)
            return self.move(target, can_rot, -1.0)
        if self.phase == 5:
            if self.near(grasp, 0.008) or self.phase_ticks > 90:
                self.goto(6)
            return self.move(grasp, can_rot, -1.0)
        if self.phase == 6:
            if self.phase_ticks > 12:
                self.goto(7)
            return self.move(grasp, can_rot, 1.0)
        if 7 <= self.phase <= 9 and self.finger_width() < 0.01 and self.phase_ticks > 10:
            self.goto(4)  # lost the can: grasp it again
        if self.phase == 7:  # lift to carrying height
            target = np.array([pos[0], pos[1], floor_z + carry_local_z - _T])
            if abs(pos[2] - target[2]) < 0.015:
                self.goto(8)
            return self.move(target, can_rot, 1.0)
        pre_insert = self.cupboard_point(np.array([_PRE_INSERT_X, 0.0, carry_local_z]))
        inside = self.cupboard_point(np.array([_INSERT_X, 0.0, carry_local_z]))
        if self.phase == 8:  # in front of the opening
            if self.near(pre_insert, 0.015):
                self.goto(9)
            return self.move(pre_insert, can_rot, 1.0)
        if self.phase == 9:  # in
            stalled_inside = self.env.can_inside() and self.phase_ticks > 45
            if self.near(inside, 0.012) or stalled_inside:
                self.goto(10)
            return self.move(inside, can_rot, 1.0)
        if self.phase == 10:  # release
            if self.phase_ticks > 25 and self.finger_width() > 0.07:
                self.goto(101)
            return self.move(inside, can_rot, -1.0)
        # Rise a little off the can before backing out.
        lift = np.array([0.0, 0.0, _RELEASE_LIFT_M])
        if self.phase == 101:
            if self.near(inside + lift, 0.015) or self.phase_ticks > 45:
                self.goto(11)
            return self.move(inside + lift, can_rot, -1.0)
        if self.phase == 11:  # back out
            clear = self.cupboard_point(np.array([_PRE_INSERT_X - 0.08, 0.0, carry_local_z]))
            out_front = self.env.to_cupboard_frame(pos)[0] < -cb.DEPTH_M / 2 - 0.12
            if out_front or self.phase_ticks > 90:
                self.goto(12)
            return self.move(clear, can_rot, -1.0)
        return self._close(q, cup_yaw, pos)

    def _close(self, q: float, cup_yaw: float, pos: Array) -> Array:
        door_rot = self.rot(cup_yaw - q + np.pi / 2)
        over_z = _T + cb.HEIGHT_M + 0.10  # above the door's top edge (door frame z)
        push_z = _T + 0.15
        outside = np.array([-0.11, -0.08, over_z])
        if self.phase == 12:  # up, above the open door
            target = np.array([pos[0], pos[1], self.door_point(outside)[2]])
            if abs(pos[2] - target[2]) < 0.02:
                self.goto(13)
            return self.move(target, door_rot, 1.0)
        if self.phase == 13:  # over to the door's outer side
            target = self.door_point(outside)
            if self.near(target, 0.02):
                self.goto(14)
            return self.move(target, door_rot, 1.0)
        if self.phase == 14:  # down beside the outer face
            target = self.door_point(np.array([-0.11, -0.08, push_z]))
            if self.near(target, 0.015):
                self.goto(15)
            return self.move(target, door_rot, 1.0)
        if self.phase == 15:  # push it shut, leading the door
            if q < _CLOSED_RAD:
                self.goto(16)
            target = self.door_point(np.array([-0.015, -0.08, push_z]), max(q - 0.4, -0.2))
            return self.move(target, door_rot, 1.0)
        target = self.cupboard_point(np.array([_PRE_INSERT_X - 0.05, 0.0, _T + cb.HEIGHT_M + 0.1]))
        return self.move(target, self.rot(cup_yaw), 1.0)
