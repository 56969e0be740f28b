"""The scripted expert for ``CupboardStowing``: hook the door open, stow the can, shut the door.

All targets are computed in the door's or the cupboard's frame from privileged state and
mapped to the world, so the cupboard's random yaw needs no special case.

Opening: the closed fingers hook the handle and pull it round the hinge (if the door never
gets open, the hand lifts out and hooks it again). Stowing: a top grasp, the wrist already at
the grasp yaw while high (one big turn on the way down folds the wrist into its limits).
Closing: the hand rises above the door, comes down on its top edge near the free edge with the
fingers across the panel, and carries the edge round the arc to about 0.4 rad; there it lets go
(the inner finger would meet the roof) and pushes the rest on the outer face, which then faces
the robot. Pushing the outer face of a wide-open door instead means reaching round its free
edge, and the wrist then presses the inner face and opens the door further.
"""

from __future__ import annotations

import numpy as np

from robot_adapters import cupboard_env as cb
from robot_adapters.experts import NEUTRAL_YAW, R_DOWN, Array, ScriptedExpert
from robot_adapters.rotations import nearest_yaw, rot_z, yaw_of_matrix

_T = cb.WALL_M
_HINGE_LOCAL = np.array([-cb.DEPTH_M / 2 - _T - cb.DOOR_GAP_M, cb.WIDTH_M / 2 + _T, 0.0])  # cupboard frame
_HANDLE_Y = -(cb.WIDTH_M + 2 * _T) + cb.HANDLE_FROM_EDGE_M  # door frame
_HOOK_X = -cb.HANDLE_STANDOFF_M + 0.03  # between the door face and the bar, nearer the bar
_PRE_INSERT_X = -cb.DEPTH_M / 2 - 0.13
_INSERT_X = -0.035  # can centre, cupboard frame: inside, but the wrist stays out
_RELEASE_LIFT_M = 0.0
_OPENED_RAD = 1.5  # about square; further, the wrist meets the door
_CLOSED_RAD = 0.05
_EDGE_GRASP_Y = -(cb.WIDTH_M + 2 * _T) + 0.06  # door frame: near the free edge, clear of the handle
_HANDOVER_RAD = 0.4  # from the edge grasp to a push on the outer face
_EDGE_GRASP_DEPTH_M = 0.015  # fingertips this far below the door's top edge


class CupboardExpert(ScriptedExpert):
    name = "cupboard_stowing"
    _tracked_yaw: float | None = None  # finger yaw chosen for the current closing phase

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

    def wrist_friendly_yaw(self, yaw: float) -> float:
        """Of the symmetric finger yaws ``yaw + k pi``, the one that keeps joint 7 mid-range.

        With the gripper pointing down, a turn of the hand's yaw turns joint 7 about as much the
        other way (an approximation: joints 1, 3 and 5 take part too). After the arm has
        reconfigured, e.g. from reaching into the cupboard to reaching over the door, the
        neutral-wrist choice of :meth:`rot` was seen to drive joint 7 into its +-2.9 rad limit.
        """
        _, rot = self.eef()
        current = yaw_of_matrix(rot @ R_DOWN.T)
        j7 = float(self.env.robots[0]._joint_positions[-1])
        best, best_score = yaw, np.inf
        for k in (-2, -1, 0, 1, 2):
            candidate = yaw + k * np.pi
            turn = float(np.angle(np.exp(1j * (candidate - current))))
            score = abs(j7 - turn) + 0.3 * abs(turn)
            if score < best_score:
                best, best_score = current + turn, score
        return float(best)

    def rot_tracked(self, yaw: float) -> Array:
        """The finger yaw ``yaw + k pi`` nearest the last one chosen (no flips mid-phase)."""
        if self._tracked_yaw is None:
            self._tracked_yaw = self.wrist_friendly_yaw(yaw)
        self._tracked_yaw = nearest_yaw(yaw, self._tracked_yaw, np.pi)
        return np.asarray(rot_z(self._tracked_yaw) @ R_DOWN, dtype=np.float64)

    def reset(self) -> None:
        super().reset()
        self._tracked_yaw = None

    # ------------------------------------------------------------------ phases

    def _act(self) -> Array:  # noqa: PLR0911, PLR0912 - one branch per phase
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
            if q > _OPENED_RAD or (q > cb.DOOR_OPEN_RAD + 0.05 and self.phase_ticks > 150):
                self.goto(3)
            elif self.phase_ticks > 300:  # slipped off the hook: lift out and hook it again
                self.goto(33)
            target = self.door_point(hook_low, min(q + 0.35, 2.2))
            return self.move(target, door_rot, 1.0)
        if self.phase == 3:  # up and out of the hook
            target = self.door_point(hook_high)
            if pos[2] > target[2] - 0.015:
                self.goto(31)
            return self.move(target, door_rot, 1.0)
        if self.phase == 33:  # retry: up out of the hook, then start over
            target = self.door_point(hook_high)
            if pos[2] > target[2] - 0.015 or self.phase_ticks > 60:
                self.goto(0)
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
            # Turn to the grasp yaw up here already: one big turn while descending can fold
            # the wrist into its joint limits.
            return self.move(target, self.rot(cup_yaw + np.pi / 2), 1.0)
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
        """Grasp the door's top edge from above and carry it shut along its arc.

        The hand comes down on the edge from above, fingers across the panel, so no link is
        ever beside the door: reaching round the free edge to push the outer face puts the
        wrist against the inner face of a wide-open door, which pushes it further open. The
        grasp point, near the free edge, moves towards the cupboard front as the door shuts,
        i.e. into the arm's comfortable reach.
        """
        edge = np.array([_T / 2, _EDGE_GRASP_Y, _T + cb.HEIGHT_M - cb.DOOR_GAP_M - _EDGE_GRASP_DEPTH_M])
        over_z = float(self.door_point(np.array([0.0, 0.0, _T + cb.HEIGHT_M + 0.09]))[2])
        can_rot = self.rot(cup_yaw + np.pi / 2)
        if self.phase == 12:  # straight up, wrist as it is, above the open door
            target = np.array([pos[0], pos[1], over_z])
            if pos[2] > over_z - 0.02 or self.phase_ticks > 90:
                self._tracked_yaw = None
                self.goto(13)
            return self.move(target, can_rot, -1.0)
        edge_rot = self.rot_tracked(cup_yaw - q)  # fingers close across the panel
        if self.phase == 13:  # above the door's top edge, open
            above = self.door_point(edge)
            target = np.array([above[0], above[1], over_z])
            if (self.near(target, 0.015) and self.phase_ticks > 10) or self.phase_ticks > 120:
                self.goto(14)
            return self.move(target, edge_rot, -1.0)
        if self.phase == 14:  # down, straddling the panel
            target = self.door_point(edge)
            if self.near(target, 0.008) or self.phase_ticks > 90:
                self.goto(15)
            return self.move(target, edge_rot, -1.0)
        if self.phase == 15:  # grip the edge
            if self.phase_ticks > 15:
                self.goto(16)
            return self.move(self.door_point(edge), edge_rot, 1.0)
        if self.phase == 16:  # carry it most of the way shut, leading the door
            if q < _HANDOVER_RAD:
                self.goto(17)
            elif self.finger_width() < 0.004 and self.phase_ticks > 10:
                self.goto(13)  # lost the edge: above it again
            target = self.door_point(edge, max(q - 0.3, -0.1))
            return self.move(target, edge_rot, 1.0)
        return self._push_shut(q, edge, edge_rot)

    def _push_shut(self, q: float, edge: Array, edge_rot: Array) -> Array:
        # Nearly shut, the inner finger would meet the roof's front: let go and push the last
        # part on the outer face, which now faces the robot.
        lifted = edge + np.array([0.0, 0.0, _EDGE_GRASP_DEPTH_M + 0.03])
        outside = np.array([-0.05, _EDGE_GRASP_Y, lifted[2]])
        face = np.array([-0.025, _EDGE_GRASP_Y, edge[2] - 0.005])  # the hand stays above the door
        if self.phase == 17:  # let go
            if self.phase_ticks > 12:
                self.goto(18)
            return self.move(self.door_point(edge), edge_rot, -1.0)
        if self.phase == 18:  # up off the edge
            target = self.door_point(lifted)
            if self.near(target, 0.012) or self.phase_ticks > 40:
                self.goto(19)
            return self.move(target, edge_rot, 1.0)
        if self.phase == 19:  # out in front of the door
            target = self.door_point(outside)
            if self.near(target, 0.012) or self.phase_ticks > 40:
                self.goto(20)
            return self.move(target, edge_rot, 1.0)
        if self.phase == 20:  # down in front of the outer face
            target = self.door_point(face)
            if self.near(target, 0.012) or self.phase_ticks > 40:
                self.goto(21)
            return self.move(target, edge_rot, 1.0)
        if self.phase == 21:  # push it shut
            if q < _CLOSED_RAD:
                self.goto(22)
            target = self.door_point(face + np.array([0.03, 0.0, 0.0]), max(q - 0.3, -0.1))
            return self.move(target, edge_rot, 1.0)
        target = self.door_point(outside, 0.0)
        return self.move(target, edge_rot, 1.0)
