// Pure WebXR controller mapping: a tracked VR controller held like a SpaceMouse cap in the air.
// No DOM or WebXR objects here (devices.js feeds plain numbers), so node's test runner covers it.
//
// Hold to intervene: while the squeeze (grip) button is held, the controller's displacement from
// where it was when the grip was pressed (the anchor) is the command, a rate like a SpaceMouse's
// cap deflection: `fullScaleM` metres (or `fullScaleRad` radians of rotation) is full speed,
// returning the hand to the anchor stops the arm. Releasing the grip sends zero at once (the
// deadman), and so does a lost pose or a controller that stopped reporting (`XR_STALE_MS`).
// The trigger closes the gripper and A/X (button 4) opens it, only while the grip is held.
// Deadzone and per-axis sensitivity are applied by the page (input.js shapeTwist), as for
// every other device.
//
// Frames: WebXR reference spaces are +x right, +y up, +z toward the user (as the user faced
// when the session started); the robot frame is +x toward the operator, +y to the operator's
// right, +z up (input.js). So, a proper rotation applied to translation and rotation alike:
//   robot x = XR +z (pull toward you),  robot y = XR +x (right),  robot z = XR +y (up).

export const XR_TO_ROBOT = Object.freeze([
  [2, 1],
  [0, 1],
  [1, 1],
]);

/** Button indices of the "xr-standard" gamepad mapping (WebXR Gamepads Module). */
export const XR_BUTTONS = Object.freeze({ trigger: 0, squeeze: 1, touchpad: 2, thumbstick: 3, primary: 4, secondary: 5 });

export const XR_DEFAULTS = Object.freeze({
  fullScaleM: 0.1, // hand displacement from the anchor that means full speed [m]
  fullScaleRad: 0.5, // hand rotation from the anchor that means full rotation rate [rad]
});

export const XR_STALE_MS = 150; // no controller update for this long: the command is zero

const ZERO = Object.freeze({ twist: Object.freeze([0, 0, 0, 0, 0, 0]), gripper: 0, gripperActive: false });

function clampUnit(v) {
  return v > 1 ? 1 : v < -1 ? -1 : v;
}

const finite = (xs, n) => Array.isArray(xs) && xs.length === n && xs.every((v) => typeof v === "number" && Number.isFinite(v));

/** Hamilton product of quaternions [x, y, z, w]. */
export function quatMultiply(a, b) {
  const [ax, ay, az, aw] = a;
  const [bx, by, bz, bw] = b;
  return [
    aw * bx + ax * bw + ay * bz - az * by,
    aw * by - ax * bz + ay * bw + az * bx,
    aw * bz + ax * by - ay * bx + az * bw,
    aw * bw - ax * bx - ay * by - az * bz,
  ];
}

export function quatConjugate([x, y, z, w]) {
  return [-x, -y, -z, w];
}

/** The rotation vector (axis * angle, radians, angle in [0, pi]) of a quaternion [x, y, z, w]. */
export function quatToRotationVector(q) {
  const n = Math.hypot(...q);
  if (!(n > 0)) return [0, 0, 0];
  let [x, y, z, w] = q.map((v) => v / n);
  if (w < 0) [x, y, z, w] = [-x, -y, -z, -w]; // the short way round
  const s = Math.hypot(x, y, z);
  if (s < 1e-12) return [2 * x, 2 * y, 2 * z]; // small angle: 2 * sin(a/2) * axis ~ a * axis
  const angle = 2 * Math.atan2(s, w);
  return [(x / s) * angle, (y / s) * angle, (z / s) * angle];
}

/**
 * The displacement of `pose` from `anchor` ({position: [x,y,z] m, orientation: [x,y,z,w]}), in
 * the reference space: translation [m] and the rotation vector [rad] that turns the anchor's
 * orientation into the pose's (about the reference space's axes).
 */
export function poseDisplacement(anchor, pose) {
  const translation = pose.position.map((v, i) => v - anchor.position[i]);
  const rotation = quatToRotationVector(quatMultiply(pose.orientation, quatConjugate(anchor.orientation)));
  return { translation, rotation };
}

function mapFrame(xr, mapping) {
  return mapping.map(([src, sign]) => sign * xr[src]);
}

/** A robot-frame twist in [-1, 1] from a displacement (before deadzone and sensitivity). */
export function displacementTwist({ translation, rotation }, settings = XR_DEFAULTS, mapping = XR_TO_ROBOT) {
  const t = mapFrame(translation, mapping).map((v) => clampUnit(v / settings.fullScaleM));
  const r = mapFrame(rotation, mapping).map((v) => clampUnit(v / settings.fullScaleRad));
  return [...t, ...r];
}

/** A pose from WebXR-like values, or null if it is missing or not finite. */
export function readPose(position, orientation) {
  if (!finite(position, 3) || !finite(orientation, 4)) return null;
  if (!(Math.hypot(...orientation) > 0.5)) return null;
  return { position: [...position], orientation: [...orientation] };
}

const pressed = (buttons, i) => Boolean(buttons[i] && (buttons[i].pressed || Number(buttons[i].value) > 0.5));

/**
 * One controller's hold-to-intervene state. `update` takes each XR frame's reading; `command`
 * is what the page adds to the operator input (zero unless the grip is held with a live pose).
 */
export class XrControllerState {
  constructor(settings = XR_DEFAULTS) {
    this.settings = { ...XR_DEFAULTS, ...settings };
    this.anchor = null; // the pose when the grip was pressed (or when tracking came back)
    this.pose = null;
    this.engaged = false; // the grip is held
    this.buttons = [];
    this.updatedAtMs = -Infinity;
    this.updates = 0;
  }

  /** One XR frame: `pose` from readPose (null: not tracked), `buttons` the gamepad's array. */
  update(pose, buttons, nowMs) {
    this.updates += 1;
    this.updatedAtMs = nowMs;
    this.buttons = Array.isArray(buttons) ? buttons.map((b) => ({ pressed: Boolean(b && b.pressed), value: Number(b && b.value) || 0 })) : [];
    const grip = pressed(this.buttons, XR_BUTTONS.squeeze);
    if (!grip || pose === null) this.anchor = null; // released, or tracking lost: re-anchor later
    else if (this.anchor === null) this.anchor = pose; // pressed now (or tracking is back)
    this.engaged = grip;
    this.pose = pose;
  }

  /** Forget everything (session ended or hidden): zero until the grip is pressed again. */
  clear() {
    this.anchor = null;
    this.pose = null;
    this.engaged = false;
    this.buttons = [];
    this.updatedAtMs = -Infinity;
  }

  /** True while the grip is held with a tracked pose and fresh updates. */
  live(nowMs) {
    return this.engaged && this.anchor !== null && this.pose !== null && nowMs - this.updatedAtMs <= XR_STALE_MS;
  }

  /** The command now; `settings` ({fullScaleM, fullScaleRad}) default to the constructor's. */
  command(nowMs, settings = this.settings) {
    if (!this.live(nowMs)) return ZERO;
    const twist = displacementTwist(poseDisplacement(this.anchor, this.pose), settings);
    const close = pressed(this.buttons, XR_BUTTONS.trigger);
    const open = pressed(this.buttons, XR_BUTTONS.primary);
    if (close && !open) return { twist, gripper: 1, gripperActive: true };
    if (open && !close) return { twist, gripper: -1, gripperActive: true };
    return { twist, gripper: 0, gripperActive: false };
  }
}
