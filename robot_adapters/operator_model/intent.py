"""What the person wants the robot to do next: their own plan, not the demos' scripted expert.

A person's plan is a short list of waypoints they choose from what they see (the object's pose),
followed with their own gains: the intended twist is ``gain_per_m x (waypoint - position)``
(translation) and ``rotation_gain_per_rad x`` the axis-angle error (rotation), each capped at
norm 1, i.e. a desired speed in the device's normalised units. The waypoints, gains and
tolerances are per person (:class:`~robot_adapters.operator_model.person.IntentParams`), so
two simulated people approach the same cube differently and neither moves like the scripted
expert that recorded the base demonstrations (which servoes with 10 per metre, straight above
the object at its own hover height). Human reaching is planned as a sequence of via-points and
executed with a speed that scales with the distance still to go: Flash & Hogan (1985), "The
coordination of arm movements", J. Neurosci. 5(7); Fitts (1954), J. Exp. Psychol. 47.

Planners: :class:`LiftIntent` (MuJoCo Lift: line up beside-above the cube, over it, descend,
close, lift), :class:`FakeReachIntent` (the fake adapter's reach-and-close task),
:mod:`~robot_adapters.operator_model.task_intents`' ``PickPlaceIntent`` and ``DoorIntent``,
:mod:`~robot_adapters.operator_model.cupboard_intent`'s ``CupboardIntent`` and, for any other
task, :class:`ExpertIntent`, which follows the scripted expert's plan: that one *is* the demos'
expert, and says so in ``name``. :func:`~robot_adapters.operator_model.planners.make_intent`
picks by task.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import numpy as np
import numpy.typing as npt

from robot_adapters.operator_model.person import IntentParams
from robot_adapters.rotations import matrix_to_axis_angle, nearest_yaw, rot_z, yaw_of_matrix

Array = npt.NDArray[np.float64]
R_DOWN = np.diag([1.0, -1.0, -1.0])  # gripper pointing down (robosuite's Panda)


class Intent(NamedTuple):
    """The person's plan at one tick."""

    twist: Array  # (6,) intended motion, normalised, norm of each part <= 1
    gripper: float  # -1 open, +1 closed
    position_m: Array  # (3,) the end effector's position now
    waypoint_m: Array  # (3,) the waypoint the person is heading for
    phase: int  # index of the plan's step (increases as the task progresses)
    tolerance_m: float  # distance at which the person takes the waypoint as reached
    # A plan of many steps groups them into stages, each a sub-goal (open the door, stow the can):
    # the decision to let go then reads the stage and where it ends, so a person does not hand
    # back at every via-point. None: every step is its own stage, ending at its waypoint.
    stage: int | None = None
    stage_goal_m: Array | None = None  # (3,) where the stage ends


class IntentSource(Protocol):
    """A planner for one person on one task."""

    name: str

    def reset(self) -> None: ...

    def plan(self) -> Intent: ...


def capped(vector: Array, limit: float = 1.0) -> Array:
    """``vector`` scaled down to norm ``limit`` if longer."""
    norm = float(np.linalg.norm(vector))
    return vector * (limit / norm) if norm > limit else vector


def toward(position: Array, waypoint: Array, gain_per_m: float) -> Array:
    """(3,) intended translation towards ``waypoint``: proportional, capped at norm 1."""
    return capped((np.asarray(waypoint) - position) * gain_per_m)


def funnel_point(position: Array, waypoint: Array, grasp: Array, hover_m: float, radius_m: float) -> Array:
    """Where a person heads while approaching ``grasp`` from above: ``waypoint``'s horizontal
    position at a height over the grasp of ``hover_m x min(1, horizontal error / radius_m)``.

    With ``radius_m`` 0 that is the hover height until lined up (a via-point, then a straight
    descent). With a funnel the descent already starts while the hand is still lining up, as in
    natural prehension, where the arm's transport and the hand's approach overlap in time
    (Jeannerod 1984, "The timing of natural prehension movements", J. Motor Behavior 16(3)) and
    a via-point is passed without stopping (Flash & Hogan 1985).
    """
    error = float(np.linalg.norm(np.asarray(grasp)[:2] - position[:2]))
    share = 1.0 if radius_m <= 0 else min(1.0, error / radius_m)
    return np.array([waypoint[0], waypoint[1], grasp[2] + hover_m * share], dtype=np.float64)


def wrapped(angle: float) -> float:
    """``angle`` in [-pi, pi)."""
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


class GraspYaw:
    """Which of an object's equivalent grasp yaws (every ``period``) a person aims the wrist at.

    Without look-ahead: the one nearest the wrist's yaw now (the smallest turn). With
    ``lookahead_s`` > 0 the person extrapolates the wrist's turning over that time and aims for
    the yaw nearest where it is going, so a wrist already turning towards another valid grasp yaw
    (the policy's habit, say) is let through instead of turned back. People predict the
    motion they watch and act on the prediction (Wolpert & Flanagan 2001, "Motor prediction",
    Curr. Biol. 11(18)), and a cube can be grasped across any pair of faces.
    """

    def __init__(self, period: float, lookahead_s: float, control_rate_hz: float) -> None:
        self.period = period
        self.lookahead_s = lookahead_s
        self.rate_hz = control_rate_hz
        self.reset()

    def reset(self) -> None:
        self._previous: float | None = None

    def target(self, object_yaw: float, wrist_yaw: float) -> float:
        """The grasp yaw to aim for, within ``period / 2`` of the predicted wrist yaw."""
        turning = 0.0 if self._previous is None else wrapped(wrist_yaw - self._previous) * self.rate_hz
        self._previous = wrist_yaw
        predicted = wrist_yaw + turning * self.lookahead_s
        return nearest_yaw(object_yaw, predicted, self.period)


def robosuite_hand(env: Any) -> tuple[Array, Array, float]:
    """(end-effector position (3,), rotation (3, 3), finger opening [m]) of a robosuite env's
    first robot; call with the adapter's lock held."""
    data = env.sim.data
    robot = env.robots[0]
    site = robot.eef_site_id["right"]
    position = np.array(data.site_xpos[site], dtype=np.float64)
    rotation = np.array(data.site_xmat[site], dtype=np.float64).reshape(3, 3)
    width = float(sum(abs(q) for q in data.qpos[robot._ref_gripper_joint_pos_indexes["right"]]))
    return position, rotation, width


class FakeReachIntent:
    """The fake adapter's task (reach a goal point, close): line up beside-above, reach, close."""

    name = "fake_reach"

    def __init__(self, adapter: Any, params: IntentParams) -> None:
        self.adapter = adapter
        self.params = params
        self.reset()

    def reset(self) -> None:
        self.phase = 0
        self._dwell = 0

    def plan(self) -> Intent:
        p = self.params
        state = self.adapter.privileged_state()
        position = np.asarray(state["ee_pos"], dtype=np.float64)
        goal = np.asarray(state["goal_pos"], dtype=np.float64)
        line_up = goal + np.array([*p.approach_offset_m, 0.5 * p.hover_m])
        if self.phase == 0 and np.linalg.norm(line_up - position) < p.waypoint_tolerance_m * 2:
            self.phase = 1
        waypoint = line_up if self.phase == 0 else goal
        if self.phase == 1 and np.linalg.norm(goal - position) < p.waypoint_tolerance_m:
            self.phase = 2
        gripper = 1.0 if self.phase == 2 else -1.0
        twist = np.zeros(6)
        twist[:3] = toward(position, waypoint, p.gain_per_m)
        return Intent(twist, gripper, position, waypoint, self.phase, p.waypoint_tolerance_m)


class LiftIntent:
    """MuJoCo Lift: line up (beside-above the cube), over it, descend, close, lift."""

    name = "lift"

    def __init__(self, adapter: Any, params: IntentParams, control_rate_hz: float = 30.0) -> None:
        self.adapter = adapter
        self.params = params
        self.rate_hz = control_rate_hz
        self.reset()

    def reset(self) -> None:
        self.phase = 0
        self._dwell_ticks = 0
        self._grasp_yaw = GraspYaw(np.pi / 2, self.params.yaw_lookahead_s, self.rate_hz)

    def _state(self) -> tuple[Array, Array, Array, Array, float, float]:
        env = self.adapter.env
        with self.adapter.lock:
            data = env.sim.data
            position, rotation, width = robosuite_hand(env)
            cube = np.array(data.body_xpos[env.cube_body_id], dtype=np.float64)
            cube_rot = np.array(data.body_xmat[env.cube_body_id], dtype=np.float64).reshape(3, 3)
            table_z = float(env.model.mujoco_arena.table_offset[2])
        return position, rotation, cube, cube_rot, table_z, width

    def plan(self) -> Intent:
        p = self.params
        position, rotation, cube, cube_rot, table_z, width = self._state()
        grasp = cube + np.array([0.0, 0.0, p.grasp_offset_m])
        above = funnel_point(position, grasp, grasp, p.hover_m, p.approach_funnel_m)
        line_up = funnel_point(
            position, grasp[:2] + p.approach_offset_m, grasp, p.hover_m, p.approach_funnel_m
        )
        lifted = np.array([grasp[0], grasp[1], table_z + p.lift_height_m])
        tol = p.waypoint_tolerance_m
        waypoints = (line_up, above, grasp, grasp, lifted)
        if self.phase in (0, 1, 2) and np.linalg.norm(waypoints[self.phase] - position) < tol:
            self.phase += 1
        if self.phase == 3:
            self._dwell_ticks += 1
            if self._dwell_ticks >= round(p.grasp_dwell_s * self.rate_hz):
                self.phase = 4
        if self.phase == 4 and width < 0.002:  # fingers shut on nothing: dropped it, start over
            self.phase, self._dwell_ticks = 0, 0
        waypoint = waypoints[self.phase]
        twist = np.zeros(6)
        twist[:3] = toward(position, waypoint, p.gain_per_m)
        yaw_now = yaw_of_matrix(rotation @ R_DOWN.T)
        yaw = self._grasp_yaw.target(yaw_of_matrix(cube_rot), yaw_now)
        target_rot = rot_z(yaw) @ R_DOWN
        error = matrix_to_axis_angle(np.asarray(target_rot @ rotation.T, dtype=np.float64))
        twist[3:] = capped(error * p.rotation_gain_per_rad)
        gripper = 1.0 if self.phase >= 3 else -1.0
        return Intent(twist, gripper, position, waypoint, self.phase, tol)


class ExpertIntent:
    """The scripted expert's plan as the intent (tasks without a planner of their own).

    The waypoint is the expert's servo target recovered from its translation command
    (``position + command / position_per_m``; nearer than the real target while the command is
    capped) and the phase is the expert's phase.
    """

    def __init__(self, expert: Any) -> None:
        self.expert = expert
        self.name = f"scripted_expert:{getattr(expert, 'name', 'expert')}"

    def reset(self) -> None:
        self.expert.reset()

    def plan(self) -> Intent:
        action = np.asarray(self.expert.act(), dtype=np.float64)
        position = np.asarray(self.expert.eef()[0], dtype=np.float64)
        gain = float(self.expert.gains.position_per_m)
        waypoint = position + action[:3] / gain
        return Intent(action[:6].copy(), float(action[6]), position, waypoint, int(self.expert.phase), 0.015)
