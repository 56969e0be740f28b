import assert from "node:assert/strict";
import test from "node:test";

import { DEFAULT_SETTINGS, shapeTwist } from "../../web_client/static/js/input.js";
import {
  displacementTwist,
  poseDisplacement,
  quatMultiply,
  quatToRotationVector,
  readPose,
  XR_BUTTONS,
  XR_DEFAULTS,
  XR_STALE_MS,
  XrControllerState,
} from "../../web_client/static/js/xr.js";

const close = (a, b, eps = 1e-9) => a.forEach((v, i) => assert.ok(Math.abs(v - b[i]) <= eps, `${a} vs ${b}`));
const IDENTITY = [0, 0, 0, 1];
const pose = (position, orientation = IDENTITY) => readPose(position, orientation);
/** A quaternion [x, y, z, w] turning `angle` rad about the unit `axis`. */
const about = (axis, angle) => [...axis.map((v) => v * Math.sin(angle / 2)), Math.cos(angle / 2)];
/** An xr-standard buttons array with the given indices held. */
const buttons = (...held) => Array.from({ length: 6 }, (_, i) => ({ pressed: held.includes(i), value: held.includes(i) ? 1 : 0 }));
const GRIP = XR_BUTTONS.squeeze;

test("rotation vectors of quaternions: axis times angle, the short way round", () => {
  close(quatToRotationVector(IDENTITY), [0, 0, 0]);
  close(quatToRotationVector(about([0, 0, 1], 0.3)), [0, 0, 0.3]);
  close(quatToRotationVector(about([1, 0, 0], -1.2)), [-1.2, 0, 0]);
  const q = about([0, 1, 0], 0.4);
  close(quatToRotationVector(q.map((v) => -v)), [0, 0.4, 0]); // -q is the same rotation
  close(quatToRotationVector(about([0, 0, 1], 1e-9)), [0, 0, 1e-9], 1e-15);
  // q * q^-1 is the identity; composing two turns about one axis adds the angles.
  close(quatToRotationVector(quatMultiply(about([0, 0, 1], 0.2), about([0, 0, 1], 0.5))), [0, 0, 0.7]);
});

test("each XR axis maps onto the robot frame: toward you is +x, right is +y, up is +z", () => {
  const anchor = pose([0.1, 1.2, -0.3]);
  const cases = [
    [[0, 0, 0.05], [0.5, 0, 0]], // pulled toward the user (XR +z)
    [[0.05, 0, 0], [0, 0.5, 0]], // right (XR +x)
    [[0, 0.05, 0], [0, 0, 0.5]], // up (XR +y)
    [[0, 0, -0.2], [-1, 0, 0]], // pushed away, beyond full scale: clamped
  ];
  for (const [delta, expected] of cases) {
    const moved = pose(anchor.position.map((v, i) => v + delta[i]));
    const twist = displacementTwist(poseDisplacement(anchor, moved));
    close(twist.slice(0, 3), expected);
    close(twist.slice(3), [0, 0, 0]);
  }
});

test("rotations map like translations (a proper rotation) and scale by fullScaleRad", () => {
  const anchor = pose([0, 1, 0], about([0, 1, 0], 0.7)); // any anchor orientation
  const turned = (axis, angle) => pose([0, 1, 0], quatMultiply(about(axis, angle), anchor.orientation));
  close(displacementTwist(poseDisplacement(anchor, turned([0, 1, 0], 0.25))).slice(3), [0, 0, 0.5]); // yaw
  close(displacementTwist(poseDisplacement(anchor, turned([0, 0, 1], 0.25))).slice(3), [0.5, 0, 0]); // roll
  close(displacementTwist(poseDisplacement(anchor, turned([1, 0, 0], -0.25))).slice(3), [0, -0.5, 0]); // pitch
  const half = displacementTwist(poseDisplacement(anchor, turned([0, 1, 0], 0.25)), { fullScaleM: 0.1, fullScaleRad: 1 });
  close(half.slice(3), [0, 0, 0.25]);
});

test("bad poses are refused: missing, non-finite, or a zero quaternion", () => {
  assert.equal(readPose(null, IDENTITY), null);
  assert.equal(readPose([0, 0], IDENTITY), null);
  assert.equal(readPose([0, Number.NaN, 0], IDENTITY), null);
  assert.equal(readPose([0, 0, 0], [0, 0, 0, 0]), null);
  assert.equal(readPose([0, 0, 0], [0, 0, Infinity, 1]), null);
  assert.deepEqual(readPose([1, 2, 3], IDENTITY), { position: [1, 2, 3], orientation: IDENTITY });
});

test("input is sent only while the grip is held: the anchor is the pose at the press", () => {
  const state = new XrControllerState();
  state.update(pose([0, 1, 0]), buttons(), 0);
  assert.deepEqual(state.command(0).twist, [0, 0, 0, 0, 0, 0]); // not held
  state.update(pose([0, 1, 0.02]), buttons(), 10);
  assert.deepEqual(state.command(10).twist, [0, 0, 0, 0, 0, 0]); // moving without the grip: nothing
  state.update(pose([0, 1, 0.02]), buttons(GRIP), 20); // pressed here: the anchor
  close(state.command(20).twist, [0, 0, 0, 0, 0, 0]);
  state.update(pose([0.03, 1, 0.07]), buttons(GRIP), 30);
  close(state.command(30).twist, [0.5, 0.3, 0, 0, 0, 0]);
  assert.equal(state.command(30).gripperActive, false);
  state.update(pose([0.03, 1, 0.07]), buttons(), 40); // released: zero at once
  assert.deepEqual(state.command(40).twist, [0, 0, 0, 0, 0, 0]);
  state.update(pose([0.03, 1, 0.07]), buttons(GRIP), 50); // pressed again: a new anchor, no jump
  close(state.command(50).twist, [0, 0, 0, 0, 0, 0]);
});

test("a controller that stops reporting, or loses tracking, commands zero (re-anchored after)", () => {
  const state = new XrControllerState();
  state.update(pose([0, 1, 0]), buttons(GRIP), 0);
  state.update(pose([0, 1, 0.05]), buttons(GRIP), 10);
  close(state.command(10).twist.slice(0, 1), [0.5]);
  assert.deepEqual(state.command(10 + XR_STALE_MS + 1).twist, [0, 0, 0, 0, 0, 0]); // no frames
  state.update(null, buttons(GRIP), 20); // tracking lost while held
  assert.deepEqual(state.command(20).twist, [0, 0, 0, 0, 0, 0]);
  state.update(pose([0, 1, 0.3]), buttons(GRIP), 30); // tracking back, far away: the new anchor
  close(state.command(30).twist, [0, 0, 0, 0, 0, 0]);
  state.update(pose([0, 1.01, 0.3]), buttons(GRIP), 40);
  close(state.command(40).twist, [0, 0, 0.1, 0, 0, 0]);
  state.clear();
  assert.deepEqual(state.command(40).twist, [0, 0, 0, 0, 0, 0]);
});

test("trigger closes and A opens the gripper, only while the grip is held", () => {
  const state = new XrControllerState();
  state.update(pose([0, 1, 0]), buttons(XR_BUTTONS.trigger), 0);
  assert.equal(state.command(0).gripperActive, false);
  state.update(pose([0, 1, 0]), buttons(GRIP, XR_BUTTONS.trigger), 10);
  assert.deepEqual([state.command(10).gripper, state.command(10).gripperActive], [1, true]);
  state.update(pose([0, 1, 0]), buttons(GRIP, XR_BUTTONS.primary), 20);
  assert.deepEqual([state.command(20).gripper, state.command(20).gripperActive], [-1, true]);
  state.update(pose([0, 1, 0]), buttons(GRIP, XR_BUTTONS.primary, XR_BUTTONS.trigger), 30);
  assert.equal(state.command(30).gripperActive, false); // both: neither
  // An analog squeeze counts from half way (value without the pressed flag).
  state.update(pose([0, 1, 0]), [{ value: 0 }, { pressed: false, value: 0.6 }], 40);
  assert.equal(state.engaged, true);
});

test("the page's deadzone and sensitivity apply to the XR twist as to any device", () => {
  const state = new XrControllerState(XR_DEFAULTS);
  state.update(pose([0, 1, 0]), buttons(GRIP), 0);
  state.update(pose([0.005, 1, 0.05]), buttons(GRIP), 10); // y 0.05 (inside the deadzone), x 0.5
  const shaped = shapeTwist(state.command(10).twist, { ...DEFAULT_SETTINGS, sensitivity: [2, 1, 1, 1, 1, 1] });
  const dz = DEFAULT_SETTINGS.deadzone;
  close(shaped, [Math.min(1, (2 * (0.5 - dz)) / (1 - dz)), 0, 0, 0, 0, 0]);
});
