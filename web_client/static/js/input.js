// Pure input mapping: SpaceMouse HID reports, held-key keyboard state, gamepad axes, deadzone
// and sensitivity. No DOM access here, so node's test runner covers all of it.
//
// Robot frame (the adapter's base frame, as in robosuite): the operator faces the robot from
// its front, so +x points toward the operator, +y to the operator's right, +z up; roll, pitch
// and yaw are rates about +x, +y, +z (right-hand rule).
//
// SpaceMouse frame (raw HID values): +X cap pushed right, +Y cap pulled toward the user,
// +Z cap pushed down; Rx, Ry, Rz rotations about those axes (right-hand rule).
// Default mapping, a proper rotation, so it applies to translation and rotation alike:
//   robot x = +HID Y (pull toward you),  robot y = +HID X (push right),  robot z = -HID Z (lift)
// i.e. pushing the cap away from you moves the gripper away from you, lifting it raises it.

import { XR_DEFAULTS } from "./xr.js";

export const AXES = Object.freeze(["x", "y", "z", "roll", "pitch", "yaw"]);

/** (source HID axis, sign) for each robot axis, applied to translation and to rotation. */
export const SPACEMOUSE_TO_ROBOT = Object.freeze([
  [1, 1],
  [0, 1],
  [2, -1],
]);

export const SPACEMOUSE_VENDOR_IDS = Object.freeze([0x256f, 0x046d]); // 3Dconnexion, Logitech

export const DEFAULT_SETTINGS = Object.freeze({
  deadzone: 0.08, // per axis, on the [-1, 1] scale, before sensitivity
  sensitivity: Object.freeze([1, 1, 1, 1, 1, 1]), // per robot axis x, y, z, roll, pitch, yaw
  spacemouseFullScale: 350, // raw HID count that maps to 1.0
  keyboardLevel: 1.0, // deflection of a held key, in [0, 1]
  xrFullScaleM: XR_DEFAULTS.fullScaleM, // VR controller: hand displacement that is full speed [m]
  xrFullScaleRad: XR_DEFAULTS.fullScaleRad, // ... hand rotation that is the full rotation rate [rad]
});

function clampUnit(v) {
  return v > 1 ? 1 : v < -1 ? -1 : v;
}

/** Validate and complete settings read from storage; bad values fall back to the defaults. */
export function normaliseSettings(raw) {
  const s = raw && typeof raw === "object" ? raw : {};
  const num = (v, lo, hi, dflt) => (typeof v === "number" && Number.isFinite(v) && v >= lo && v <= hi ? v : dflt);
  const sens = Array.isArray(s.sensitivity) && s.sensitivity.length === 6 ? s.sensitivity : [];
  return {
    deadzone: num(s.deadzone, 0, 0.9, DEFAULT_SETTINGS.deadzone),
    sensitivity: AXES.map((_, i) => num(sens[i], 0, 4, DEFAULT_SETTINGS.sensitivity[i])),
    spacemouseFullScale: num(s.spacemouseFullScale, 1, 32767, DEFAULT_SETTINGS.spacemouseFullScale),
    keyboardLevel: num(s.keyboardLevel, 0, 1, DEFAULT_SETTINGS.keyboardLevel),
    xrFullScaleM: num(s.xrFullScaleM, 0.01, 1, DEFAULT_SETTINGS.xrFullScaleM),
    xrFullScaleRad: num(s.xrFullScaleRad, 0.05, Math.PI, DEFAULT_SETTINGS.xrFullScaleRad),
  };
}

/** Zero inside the deadzone, rescaled outside it so the output is continuous and reaches 1. */
export function applyDeadzone(value, deadzone) {
  const a = Math.abs(value);
  if (a <= deadzone) return 0;
  return Math.sign(value) * Math.min(1, (a - deadzone) / (1 - deadzone));
}

/** Deadzone then per-axis sensitivity, clamped to [-1, 1]. `twist` has 6 values. */
export function shapeTwist(twist, settings) {
  return twist.map((v, i) => clampUnit(applyDeadzone(clampUnit(v), settings.deadzone) * settings.sensitivity[i]));
}

/** Sum the sources' twists per axis and clamp. */
export function combineTwists(twists) {
  const out = [0, 0, 0, 0, 0, 0];
  for (const t of twists) for (let i = 0; i < 6; i++) out[i] += t[i];
  return out.map(clampUnit);
}

// ------------------------------------------------------------------------------ SpaceMouse

export function newSpaceMouseState() {
  return { translation: [0, 0, 0], rotation: [0, 0, 0], buttons: 0, reports: 0 };
}

function readAxes(bytes, offset, fullScale) {
  const view = new DataView(bytes.buffer, bytes.byteOffset + offset, 6);
  return [0, 2, 4].map((o) => clampUnit(view.getInt16(o, true) / fullScale));
}

/**
 * Update `state` from one HID input report (`data` without the report id byte, as WebHID
 * delivers it). Report 1: translation (3 x int16 LE), or all six axes (12 bytes) on devices
 * that send them together; report 2: rotation (3 x int16 LE); report 3: button bitmask (LE).
 * Returns true when the report was understood.
 */
export function parseSpaceMouseReport(state, reportId, data, fullScale = DEFAULT_SETTINGS.spacemouseFullScale) {
  const bytes = data instanceof Uint8Array ? data : new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  if (reportId === 1 && bytes.length >= 6) {
    state.translation = readAxes(bytes, 0, fullScale);
    if (bytes.length >= 12) state.rotation = readAxes(bytes, 6, fullScale);
  } else if (reportId === 2 && bytes.length >= 6) {
    state.rotation = readAxes(bytes, 0, fullScale);
  } else if (reportId === 3 && bytes.length >= 1) {
    let mask = 0;
    for (let i = 0; i < Math.min(bytes.length, 4); i++) mask |= bytes[i] << (8 * i);
    state.buttons = mask >>> 0;
  } else {
    return false;
  }
  state.reports += 1;
  return true;
}

function mapFrame(hid, mapping) {
  return mapping.map(([src, sign]) => sign * hid[src]);
}

/** The SpaceMouse state as a robot-frame twist and gripper (left button closes, right opens). */
export function spaceMouseCommand(state, mapping = SPACEMOUSE_TO_ROBOT) {
  const twist = [...mapFrame(state.translation, mapping), ...mapFrame(state.rotation, mapping)];
  return { twist, ...gripperFromButtons((state.buttons & 1) !== 0, (state.buttons & 2) !== 0) };
}

function gripperFromButtons(close, open) {
  if (close && !open) return { gripper: 1, gripperActive: true };
  if (open && !close) return { gripper: -1, gripperActive: true };
  return { gripper: 0, gripperActive: false };
}

// -------------------------------------------------------------------------------- keyboard

/** KeyboardEvent.code -> [robot axis index, sign]; layout independent (physical keys). */
export const KEY_BINDINGS = Object.freeze({
  KeyW: [0, -1], // away from you
  KeyS: [0, 1], // toward you
  KeyA: [1, -1], // left
  KeyD: [1, 1], // right
  KeyR: [2, 1], // up
  KeyF: [2, -1], // down
  KeyU: [3, -1], // roll -
  KeyO: [3, 1], // roll +
  KeyI: [4, -1], // pitch -
  KeyK: [4, 1], // pitch +
  KeyJ: [5, 1], // yaw + (turn left seen from above)
  KeyL: [5, -1], // yaw -
});
export const KEY_GRIPPER_CLOSE = "Space";
export const KEY_GRIPPER_OPEN = "KeyB";

/** Held-key state: key-down adds, key-up removes, auto-repeats are ignored. */
export class KeyboardState {
  constructor() {
    this.held = new Set();
  }

  static handles(code) {
    return code in KEY_BINDINGS || code === KEY_GRIPPER_CLOSE || code === KEY_GRIPPER_OPEN;
  }

  /** Returns true when the key is ours (the caller then prevents the default action). */
  keyDown(code, repeat = false) {
    if (!KeyboardState.handles(code)) return false;
    if (!repeat) this.held.add(code);
    return true;
  }

  keyUp(code) {
    if (!KeyboardState.handles(code)) return false;
    this.held.delete(code);
    return true;
  }

  /** Forget every key (focus lost, page hidden): the next command is zero. */
  clear() {
    this.held.clear();
  }

  get active() {
    return this.held.size > 0;
  }

  command(level = DEFAULT_SETTINGS.keyboardLevel) {
    const twist = [0, 0, 0, 0, 0, 0];
    for (const code of this.held) {
      const binding = KEY_BINDINGS[code];
      if (binding) twist[binding[0]] += binding[1] * level;
    }
    return {
      twist: twist.map(clampUnit),
      ...gripperFromButtons(this.held.has(KEY_GRIPPER_CLOSE), this.held.has(KEY_GRIPPER_OPEN)),
    };
  }
}

// --------------------------------------------------------------------------------- gamepad

/**
 * A "standard" mapping gamepad as a twist: left stick x/y translation (up = away), triggers
 * z (RT up, LT down), right stick roll/pitch, shoulder buttons yaw; A closes, B opens the
 * gripper. `axes` and `buttons` are the Gamepad API arrays (buttons as {value, pressed}).
 */
export function gamepadCommand(axes, buttons) {
  const ax = (i) => (typeof axes[i] === "number" ? axes[i] : 0);
  const val = (i) => (buttons[i] ? Number(buttons[i].value ?? (buttons[i].pressed ? 1 : 0)) : 0);
  const pressed = (i) => Boolean(buttons[i] && (buttons[i].pressed || buttons[i].value > 0.5));
  const twist = [ax(1), ax(0), val(7) - val(6), ax(2), ax(3), val(4) - val(5)].map(clampUnit);
  return { twist, ...gripperFromButtons(pressed(0), pressed(1)) };
}
