"""A person's own planners for robosuite's PickPlaceCan and Door (:mod:`.intent` has Lift's).

Each reads the scene as a person sees it (the object's or handle's pose) and heads for its own
waypoints with the person's :class:`~robot_adapters.operator_model.person.IntentParams`: their
hover height, lining-up offset, lift height, tolerance, dwell and gains. Neither reproduces the
scripted experts of :mod:`robot_adapters.experts` that recorded the demonstrations:

* :class:`PickPlaceIntent`: line up beside-above the can, over it, descend, close, lift straight
  up to the person's carry height, carry over the goal bin's quadrant (a point of the person's
  own choosing in it, see ``PickPlaceIntent._scene``), lower, open. The expert instead servoes with 10 per
  metre, hovers 12 cm above the can, carries at the bin height + 20 cm and aims 45 % of the way
  from its quadrant to the bin centre.
* :class:`DoorIntent`: line up above the handle, descend onto it at the person's own point along
  the bar, close, then pull round the hinge with the person's lead (``_PULL_LEAD_M`` x the gain
  gives the intended pulling speed) until the door is open, then let go. The expert pulls with a
  fixed 6 cm lead at its gain of 10 per metre.

A person who sees the object slip out (the fingers shut on nothing) starts again from lining up,
like :class:`~robot_adapters.operator_model.intent.LiftIntent`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from robot_adapters.operator_model.intent import (
    R_DOWN,
    Array,
    Intent,
    capped,
    funnel_point,
    robosuite_hand,
    toward,
)
from robot_adapters.operator_model.person import IntentParams
from robot_adapters.rotations import matrix_to_axis_angle, nearest_yaw, rot_z, yaw_of_matrix

_EMPTY_GRIP_M = 0.002  # finger opening below this: closed on nothing
# People lift a can clear of the bins' walls whatever their habit: held at its middle, the can
# caught the wall between the bins below 12 cm over the bin floor; 16 cm clears it with a margin.
_MIN_CARRY_OVER_BIN_M = 0.16
_LOST_M = 0.06  # the can this far from the hand is not in it
_RELEASE_OVER_BIN_M = 0.10  # a person lowers the can to about 10 cm over the floor, then opens
_DROP_TOWARDS_CENTRE = 0.4  # the quadrant's far corner is at the Panda's reach: people aim inside
_PULL_LEAD_M = 0.08  # how far ahead of the handle along its arc a person pulls
_HANDLE_GRASP_ALONG_M = 0.03  # the person's grasp point along the bar, from the handle site
_STALL_S = 0.5  # no progress for this long near a waypoint: the person takes it as reached
_STALL_RADIUS = 4.0  # ... within this many of their tolerances


class _RobosuiteIntent:
    """Shared by the robosuite planners: phases, the stall rule, the dwell and the wrist's rotation."""

    def __init__(self, adapter: Any, params: IntentParams, control_rate_hz: float = 30.0) -> None:
        self.adapter = adapter
        self.params = params
        self.rate_hz = control_rate_hz
        self.reset()

    def reset(self) -> None:
        self.phase = 0
        self._dwell_ticks = 0
        self._best_m = np.inf  # nearest approach to the current waypoint
        self._stalled_ticks = 0

    def _advance(self, phase: int) -> None:
        self.phase = phase
        self._dwell_ticks, self._best_m, self._stalled_ticks = 0, np.inf, 0

    def _reached(self, waypoint: Array, position: Array, tol_m: float) -> bool:
        """Within the person's tolerance, or near it and no longer getting closer.

        A hand pushed down onto an object (or a door) stops short of a waypoint inside it; a
        person then takes it as reached: after ``_STALL_S`` without coming 1 mm nearer while within
        ``_STALL_RADIUS`` tolerances (the scripted experts use a tick timeout instead).
        """
        distance = float(np.linalg.norm(waypoint - position))
        if distance < self._best_m - 0.001:
            self._best_m, self._stalled_ticks = distance, 0
        else:
            self._stalled_ticks += 1
        stalled = self._stalled_ticks >= round(_STALL_S * self.rate_hz) and distance < _STALL_RADIUS * tol_m
        return distance < tol_m or stalled

    def _dwelt(self) -> bool:
        """Count a tick of holding the gripper closed; True once the person's dwell has passed."""
        self._dwell_ticks += 1
        return self._dwell_ticks >= round(self.params.grasp_dwell_s * self.rate_hz)

    def _rotate(self, rotation: Array, target: Array) -> Array:
        error = matrix_to_axis_angle(np.asarray(target @ rotation.T, dtype=np.float64))
        return capped(error * self.params.rotation_gain_per_rad)


class PickPlaceIntent(_RobosuiteIntent):
    """PickPlaceCan: grasp the can from above, carry it over its bin quadrant, lower, release."""

    name = "pick_place_can"

    def _scene(self) -> tuple[Array, Array, float, float, Array, Array]:
        """End effector, opening, the table's height, the can and the person's drop point."""
        env = self.adapter.env
        with self.adapter.lock:
            position, rotation, width = robosuite_hand(env)
            obj = env.objects[env.object_id]
            can = np.array(env.sim.data.body_xpos[env.obj_body_id[obj.name]], dtype=np.float64)
            quadrant = np.array(env.target_bin_placements[env.object_id], dtype=np.float64)
            bin_centre = np.array(env.bin2_pos, dtype=np.float64)
            table_z = float(env.bin1_pos[2])
        drop = quadrant + _DROP_TOWARDS_CENTRE * (bin_centre - quadrant)
        drop[:2] += np.asarray(self.params.approach_offset_m)  # the person's own spot in it
        drop[2] = bin_centre[2]
        return position, rotation, width, table_z, can, drop

    def plan(self) -> Intent:
        p = self.params
        position, rotation, width, table_z, can, drop = self._scene()
        bin_z = float(drop[2])
        grasp = can + np.array([0.0, 0.0, p.grasp_offset_m])
        above = funnel_point(position, grasp, grasp, p.hover_m, p.approach_funnel_m)
        line_up = funnel_point(
            position, grasp[:2] + p.approach_offset_m, grasp, p.hover_m, p.approach_funnel_m
        )
        carry_z = max(table_z + p.lift_height_m, bin_z + _MIN_CARRY_OVER_BIN_M)
        lifted = np.array([position[0], position[1], carry_z]) if self.phase == 4 else grasp
        over_bin = np.array([drop[0], drop[1], carry_z])
        lowered = np.array([drop[0], drop[1], bin_z + _RELEASE_OVER_BIN_M])
        tol = p.waypoint_tolerance_m
        if self.phase in (0, 1, 2) and self._reached((line_up, above, grasp)[self.phase], position, tol):
            self._advance(self.phase + 1)
        if self.phase == 3 and self._dwelt():
            self._advance(4)
        if self.phase == 4 and position[2] > carry_z - 2 * tol:
            self._advance(5)
        if self.phase == 5 and self._reached(np.array([*over_bin[:2], position[2]]), position, 2 * tol):
            self._advance(6)  # over it (horizontally), or as far as the arm goes
        if self.phase == 6 and self._reached(lowered, position, 2 * tol):
            self._advance(7)
        lost = width < _EMPTY_GRIP_M or np.linalg.norm(can - position) > _LOST_M
        if self.phase in (4, 5, 6) and lost:  # it slipped out (the person sees it fall): start over
            self._advance(0)
        withdrawn = lowered + np.array([0.0, 0.0, p.hover_m])  # let go, then take the hand away
        waypoints = (line_up, above, grasp, grasp, lifted, over_bin, lowered, withdrawn)
        waypoint = waypoints[self.phase]
        twist = np.zeros(6)
        twist[:3] = toward(position, waypoint, p.gain_per_m)
        twist[3:] = self._rotate(rotation, R_DOWN)  # a can is round: only keep the hand pointing down
        gripper = 1.0 if 3 <= self.phase <= 6 else -1.0
        return Intent(twist, gripper, position, waypoint, self.phase, tol)


class DoorIntent(_RobosuiteIntent):
    """Door: line up above the handle, descend onto it, close, pull round the hinge, let go."""

    name = "door"

    def _scene(self) -> tuple[Array, Array, float, Array, Array, Array, Array, bool]:
        env = self.adapter.env
        with self.adapter.lock:
            position, rotation, width = robosuite_hand(env)
            data = env.sim.data
            handle = np.array(data.site_xpos[env.door_handle_site_id], dtype=np.float64)
            handle_rot = np.array(data.site_xmat[env.door_handle_site_id], dtype=np.float64).reshape(3, 3)
            joint = env.sim.model.joint_name2id(env.door.hinge_joint)
            anchor = np.array(data.xanchor[joint], dtype=np.float64)
            axis = np.array(data.xaxis[joint], dtype=np.float64)
            opened = bool(env._check_success())
        return position, rotation, width, handle, handle_rot, anchor, axis, opened

    def plan(self) -> Intent:
        p = self.params
        position, rotation, width, handle, handle_rot, anchor, axis, opened = self._scene()
        grasp = handle - handle_rot[:, 0] * _HANDLE_GRASP_ALONG_M + np.array([0.0, 0.0, p.grasp_offset_m])
        above = funnel_point(position, grasp, grasp, p.hover_m, p.approach_funnel_m)
        line_up = funnel_point(
            position, grasp[:2] + p.approach_offset_m, grasp, p.hover_m, p.approach_funnel_m
        )
        radius = grasp - anchor
        radius[2] = 0.0
        tangent = np.cross(axis, radius)
        tangent /= max(float(np.linalg.norm(tangent)), 1e-9)
        pulled = grasp + tangent * _PULL_LEAD_M
        tol = p.waypoint_tolerance_m
        if self.phase in (0, 1, 2) and self._reached((line_up, above, grasp)[self.phase], position, tol):
            self._advance(self.phase + 1)
        if self.phase == 3 and self._dwelt():
            self._advance(4)
        if self.phase == 4 and opened:
            self._advance(5)
        if self.phase == 4 and width < _EMPTY_GRIP_M:  # slipped off the handle: start over
            self._advance(0)
        waypoint = (line_up, above, grasp, grasp, pulled, position)[self.phase]
        twist = np.zeros(6)
        twist[:3] = toward(position, waypoint, p.gain_per_m)
        # The fingers close along the bar: the hand's yaw is the handle's normal + 90 degrees, the
        # one of the two equivalent ones nearer the hand's yaw now.
        normal = handle_rot[:, 1]
        yaw_now = yaw_of_matrix(rotation @ R_DOWN.T)
        yaw = nearest_yaw(float(np.arctan2(normal[1], normal[0]) + np.pi / 2), yaw_now, np.pi)
        twist[3:] = self._rotate(rotation, rot_z(yaw) @ R_DOWN)
        gripper = 1.0 if 3 <= self.phase <= 4 else -1.0
        return Intent(twist, gripper, position, waypoint, self.phase, tol)
