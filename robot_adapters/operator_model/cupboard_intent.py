"""A person's own planner for CupboardStowing: pull the door open by its handle, stow the can,
push the door shut.

The plan, read from what the person sees (the can, the cupboard and its door, the door's angle)
and followed with the person's :class:`~robot_adapters.operator_model.person.IntentParams`
(hover, lining-up offset, approach funnel, lift height, tolerance, dwell and gains):

* open (phases 0-3): line up over the handle at the person's hover above the bar, over it, down
  into the gap between bar and door with the fingers closed, and pull round the hinge, leading
  the handle along its arc, until the door is about square or stops opening;
* stow (4-15): up over the door's top by the person's hover, across, cutting the corner down to
  the lining-up point once within a hover of it, funnel onto the can's top, down its sides,
  close for the dwell, lift it a quarter of the person's lift height clear of the cupboard
  floor, out in front of the cupboard, along to the opening, in (aiming for the middle of the
  shelf) until the whole can is inside, stop and open, back out low;
* shut (16-20): up over the door again, over its outer face near the free edge, down beside it
  with the hand along the panel, and push it round the hinge until it looks shut.

Via-points are passed at speed (Flash & Hogan 1985): the speed is set by the distance to the
waypoint after them. The scripted expert (:mod:`robot_adapters.cupboard_expert`, which recorded
the demos) instead servoes at 10 per metre and stops at every target: it hooks 3 cm from the bar
and 4.5 cm above its foot, pulls 0.35 rad ahead of the door to 1.5 rad, crosses 11 cm over the
roof to straight above the can and descends from 10 cm over it, carries the can diagonally to
12 cm in front of the cupboard and in to 3.5 cm short of its centre before it lets go, and shuts
the door another way: it grips the door's top edge, carries it to 0.4 rad, lets go and pushes
the outer face from the front. A waypoint the hand cannot reach counts as reached once progress
stops (``_RobosuiteIntent._reached``); a can that slips out is grasped again, a handle that slips
off the hand is hooked again, a door that gets away from the hand is pushed again.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from robot_adapters import cupboard_env as cb
from robot_adapters.operator_model.intent import R_DOWN, Array, Intent, funnel_point, robosuite_hand, wrapped
from robot_adapters.operator_model.task_intents import _EMPTY_GRIP_M, _LOST_M, _STALL_S, _RobosuiteIntent
from robot_adapters.rotations import nearest_yaw, rot_z, yaw_of_matrix

_T = cb.WALL_M
_DOOR_WIDTH_M = cb.WIDTH_M + 2 * _T
_DOOR_TOP_M = _T + cb.HEIGHT_M - cb.DOOR_GAP_M  # above the cupboard's base
_BAR_TOP_M = _T + cb.HANDLE_TOP_M
# Door frame (origin on the hinge, x out of the inner face, y along the panel, z up). To open it a
# person puts the closed fingers in the middle of the gap between bar and door, half-way up the
# bar. To shut it they push the outer face near the free edge, 10 cm under the top, so that the
# wrist (20 cm above the fingers, towards the robot) passes over the door: lower, it meets the
# panel of a door open past square.
_HOOK = np.array([-cb.HANDLE_STANDOFF_M / 2, -_DOOR_WIDTH_M + cb.HANDLE_FROM_EDGE_M, _T + 0.13])
_PUSH = np.array([-0.05, -_DOOR_WIDTH_M + 0.05, _DOOR_TOP_M - 0.10])
_LEAD_M = 0.15  # how far ahead of the door, along the handle's arc, a person pulls or pushes
# A person pulls towards a little past square and takes the door as open within _OPEN_TOL_RAD of
# it, or once it stops opening on the way (the wrist meets the door near square).
_OPEN_RAD = 1.55
_OPEN_TOL_RAD = 0.1
_SHUT_RAD = 0.06  # "shut" to the eye (the task counts it below cb.DOOR_CLOSED_RAD, 0.12)
_PAST_SHUT_RAD = -0.15  # a person pushes on through the closed position
_OPEN_ENOUGH_RAD = 1.2  # if the handle slips off now, the hand with the can pushes the rest
_OFF_DOOR_M = 0.1  # the hand this far from its point on the door: it is out of the gap, or off
# Pulling, the hand turns with the door by only half its angle: turned fully, the wrist meets the
# door face near square (only the fingers are in the gap). Going down beside the panel to push,
# the hand must be along it: turned across it, its ends meet the panel.
_TURN_WITH_DOOR = 0.5
_ALIGNED_RAD = 0.15  # the hand this near its yaw before going down at the door
_CARRY_CLEAR_FRACTION = 0.25  # of the person's lift height: the can's clearance over the floor
_IN_FRONT_M = 0.10  # the hand this far in front of the cupboard before going along or in
_INSERT_X = 0.0  # cupboard frame: a person aims for the middle of the shelf
_CAN_IN_X = -cb.DEPTH_M / 2 + cb.CAN_RADIUS_M  # the whole can past the front: let go
# Three quarters of it past the front also do once the arm goes no further (its forearm meets the
# open door, or the wrist the roof): the shutting door pushes the can the rest of the way.
_CAN_MOSTLY_IN_X = -cb.DEPTH_M / 2 + cb.CAN_RADIUS_M / 2
_RELEASED_M = 2 * cb.CAN_RADIUS_M + 0.01  # finger opening clear of the can
# Waypoints taken as reached within so many of the person's tolerances: over and at the can one;
# into the gap and beside the door two (the gap is 11 cm wide, a push needs no aim), and so the
# via-points before a move straight down or in; the other via-points three.
_TOLERANCES = {0: 3, 1: 2, 2: 2, 6: 3, 7: 1, 8: 1, 11: 3, 12: 2, 15: 3, 17: 2, 18: 2}
_VIA = frozenset({0, 4, 5, 6, 10, 11, 15, 16})  # passed at speed (see the module docstring)
_CARRYING = frozenset({10, 11, 12, 13})
# The plan's sub-goals, as (first phase, the phase whose waypoint ends it): open the door, reach
# the can, grasp it, carry it in, let go and back out, shut the door. A person hands back after
# one (``decision.py``), not at each of the 21 steps' via-points: released at every step, the
# policy took over between the via-points and the person had to take over again each time.
_STAGES = ((0, 3), (4, 8), (9, 9), (10, 13), (14, 15), (16, 19))


class _Scene(NamedTuple):
    position: Array  # the hand's
    rotation: Array
    width: float  # finger opening [m]
    can: Array
    origin: Array  # the cupboard's base, centre of its footprint
    hinge: Array  # the hinge axis at the base's height
    cupboard_yaw: float
    door_rad: float

    def on_door(self, local: Array, angle: float) -> Array:
        """World point of a door-frame point with the door at ``angle``."""
        return np.asarray(self.hinge + rot_z(self.cupboard_yaw - angle) @ local, dtype=np.float64)

    def in_cupboard(self, x: float, y: float, z: float) -> Array:
        return np.asarray(self.origin + rot_z(self.cupboard_yaw) @ np.array([x, y, z]), dtype=np.float64)

    def can_local(self) -> Array:
        return rot_z(-self.cupboard_yaw) @ (self.can - self.origin)


class CupboardIntent(_RobosuiteIntent):
    """CupboardStowing: pull the door open by its handle, stow the can, push the door shut."""

    name = "cupboard_stowing"

    def _scene(self) -> _Scene:
        env = self.adapter.env
        with self.adapter.lock:
            position, rotation, width = robosuite_hand(env)
            data = env.sim.data
            can = np.array(data.body_xpos[env.can_body_id], dtype=np.float64)
            origin = np.array(data.body_xpos[env.cupboard_body_id], dtype=np.float64)
            door = env.sim.model.body_name2id(env.cupboard.naming_prefix + "door")
            hinge = np.array(data.body_xpos[door], dtype=np.float64)
            yaw, angle = float(env.cupboard_yaw), float(env.door_angle())
        return _Scene(position, rotation, width, can, origin, hinge, yaw, angle)

    def _waypoints(self, s: _Scene) -> tuple[Array, ...]:
        p, pos = self.params, s.position
        hook, push = s.on_door(_HOOK, s.door_rad), s.on_door(_PUSH, s.door_rad)
        over_bar = hook + np.array([0.0, 0.0, _BAR_TOP_M + p.hover_m - _HOOK[2]])
        # The person's lining-up offset in the door's frame, on their side of the gap (never into
        # the panel), reached up first: the hand starts beside the bar's top, and across from
        # there its fingers catch on the bar.
        ox, oy = p.approach_offset_m
        line_up_bar = s.on_door(_HOOK + np.array([-abs(ox), oy, over_bar[2] - hook[2]]), s.door_rad)
        if pos[2] < over_bar[2] - p.hover_m / 2:
            line_up_bar = np.array([pos[0], pos[1], over_bar[2]])
        over_z = s.origin[2] + _DOOR_TOP_M + p.hover_m
        lead = _LEAD_M / float(np.hypot(_HOOK[0], _HOOK[1]))
        grasp = s.can + np.array([0.0, 0.0, p.grasp_offset_m])
        # The funnel ends on the can's top, the fingers then go down its sides: ended at the grasp,
        # open fingers lined up beside the can come down on its rim.
        top = grasp + np.array([0.0, 0.0, cb.CAN_HALF_HEIGHT_M])
        above = funnel_point(pos, grasp, top, p.hover_m, p.approach_funnel_m)
        # Lined up on the can's open side: offset towards the cupboard, the forearm comes down on
        # its roof (a can next to its front corner is just within the arm's clear reach).
        offset = np.asarray(p.approach_offset_m)
        offset *= -1.0 if offset @ (s.origin - s.can)[:2] > 0 else 1.0
        line_up = funnel_point(pos, grasp[:2] + offset, top, p.hover_m, p.approach_funnel_m)
        carry_z = _T + cb.CAN_HALF_HEIGHT_M + _CARRY_CLEAR_FRACTION * p.lift_height_m + p.grasp_offset_m
        front_x = -cb.DEPTH_M / 2 - _T - _IN_FRONT_M
        return (
            line_up_bar,  # 0 line up over the handle
            over_bar,  # 1
            hook,  # 2 down into the gap
            s.on_door(_HOOK, s.door_rad + lead),  # 3 pull it open
            np.array([pos[0], pos[1], over_z]),  # 4 up over the door
            np.array([line_up[0], line_up[1], over_z]),  # 5 across
            line_up,  # 6
            above,  # 7 over the can's top
            grasp,  # 8
            grasp,  # 9 close
            np.array([pos[0], pos[1], s.origin[2] + carry_z]),  # 10 lift
            s.in_cupboard(front_x, float(s.can_local()[1]), carry_z),  # 11 out in front
            s.in_cupboard(front_x, 0.0, carry_z),  # 12 in front of the opening
            s.in_cupboard(_INSERT_X, 0.0, carry_z),  # 13 in
            pos,  # 14 stop and let go
            s.in_cupboard(front_x, 0.0, s.can[2] - s.origin[2]),  # 15 out, low: the wrist off the roof
            np.array([pos[0], pos[1], over_z]),  # 16 up over the door
            np.array([push[0], push[1], over_z]),  # 17 over its outer face
            push,  # 18 down beside it
            s.on_door(_PUSH, max(s.door_rad - lead, _PAST_SHUT_RAD)),  # 19 push it shut
            pos,  # 20 done
        )

    def _hand_yaw(self, s: _Scene) -> float:
        """Fingers across the cupboard (none behind the can), or along the door: half turned with
        it while pulling, fully to push; of the two symmetric yaws, the one nearer the hand's."""
        turn = _TURN_WITH_DOOR if self.phase <= 4 else 1.0 if self.phase >= 17 else 0.0
        yaw = s.cupboard_yaw + np.pi / 2 - turn * s.door_rad
        now = yaw_of_matrix(s.rotation @ R_DOWN.T)
        return nearest_yaw(yaw, now, np.pi)

    def _update_phase(self, s: _Scene, waypoints: tuple[Array, ...]) -> None:
        p, pos, phase = self.params, s.position, self.phase
        over_z = waypoints[17][2]
        can_x = float(s.can_local()[0])
        if phase in _TOLERANCES:
            reached = self._reached(waypoints[phase], pos, _TOLERANCES[phase] * p.waypoint_tolerance_m)
            aligned = abs(wrapped(self._hand_yaw(s) - yaw_of_matrix(s.rotation @ R_DOWN.T))) < _ALIGNED_RAD
            if reached and (aligned or phase not in (1, 17)):  # along the door before going down
                self._advance(phase + 1)
        elif phase == 3:  # the handle's travel along its arc: near open, or no longer opening
            arc = np.array([np.hypot(_HOOK[0], _HOOK[1])])
            if self._reached(arc * _OPEN_RAD, arc * s.door_rad, arc * _OPEN_TOL_RAD):
                self._advance(4)
        elif phase in (4, 16) and pos[2] > over_z - p.hover_m / 2:
            self._advance(phase + 1)  # clear of the door's top: on across, still rising
        elif phase == 5 and np.linalg.norm((waypoints[5] - pos)[:2]) < p.hover_m:
            self._advance(6)  # within a hover of it: head down to line up, cutting the corner
        elif phase == 9 and self._dwelt():
            self._advance(10)
        elif phase == 10 and pos[2] > waypoints[10][2] - 2 * p.waypoint_tolerance_m:
            self._advance(11)
        elif phase == 13:
            stopped = self._reached(waypoints[13], pos, p.waypoint_tolerance_m) or self._stalled()
            if can_x > _CAN_IN_X or (can_x > _CAN_MOSTLY_IN_X and stopped):
                self._advance(14)
        elif phase == 14 and s.width > _RELEASED_M and self._dwelt():
            self._advance(15)
        elif phase == 19 and s.door_rad < _SHUT_RAD:
            self._advance(20)

    def _recover(self, s: _Scene, waypoints: tuple[Array, ...]) -> None:
        """Start a step again when what the person holds or pushes got away from the hand."""
        pos = s.position
        if self.phase in (2, 3) and np.linalg.norm(waypoints[2] - pos) > _OFF_DOOR_M:
            if self.phase == 3 and s.door_rad > _OPEN_ENOUGH_RAD:
                self._advance(4)  # slipped off the handle, but open enough
            elif self.phase == 3 or self._stalled():  # off it, or stuck above the gap
                self._advance(0)  # hook it again
        if self.phase == 19 and np.linalg.norm(waypoints[18] - pos) > _OFF_DOOR_M:
            self._advance(16)  # the door got away from the hand: over it and push again
        lost = s.width < _EMPTY_GRIP_M or np.linalg.norm(s.can - pos) > _LOST_M
        if self.phase in _CARRYING and lost:  # it slipped out: grasp it again, or leave it if in
            self._advance(15 if s.can_local()[0] > _CAN_MOSTLY_IN_X else 6)

    def _stalled(self) -> bool:
        """No progress for ``_STALL_S`` (as counted by the last ``_reached``), however far."""
        return self._stalled_ticks >= round(_STALL_S * self.rate_hz)

    def plan(self) -> Intent:
        p, s = self.params, self._scene()
        waypoints = self._waypoints(s)
        self._update_phase(s, waypoints)
        self._recover(s, waypoints)
        waypoint, pos = waypoints[self.phase], s.position
        ahead = float(np.linalg.norm(waypoints[self.phase + 1] - waypoint)) if self.phase in _VIA else 0.0
        error = waypoint - pos
        distance = float(np.linalg.norm(error))
        twist = np.zeros(6)
        if distance > 0:
            twist[:3] = error / distance * min(1.0, p.gain_per_m * (distance + ahead))
        twist[3:] = self._rotate(s.rotation, rot_z(self._hand_yaw(s)) @ R_DOWN)
        gripper = -1.0 if 5 <= self.phase <= 8 or self.phase in (14, 15) else 1.0
        stage = max(i for i, (first, _) in enumerate(_STAGES) if self.phase >= first)
        goal = waypoints[_STAGES[stage][1]]
        return Intent(twist, gripper, pos, waypoint, self.phase, p.waypoint_tolerance_m, stage, goal)
