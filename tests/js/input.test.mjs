import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import test from "node:test";

import {
  applyDeadzone,
  combineTwists,
  DEFAULT_SETTINGS,
  gamepadCommand,
  KEY_BINDINGS,
  KeyboardState,
  newSpaceMouseState,
  normaliseSettings,
  parseSpaceMouseReport,
  shapeTwist,
  spaceMouseCommand,
} from "../../web_client/static/js/input.js";

const reports = JSON.parse(readFileSync(new URL("./fixtures/spacemouse_reports.json", import.meta.url)));
const report = (name) => reports.find((r) => r.name === name);
const bytes = (r) => new Uint8Array(Buffer.from(r.hex, "hex"));
const close = (a, b, eps = 1e-12) => a.forEach((v, i) => assert.ok(Math.abs(v - b[i]) <= eps, `${a} vs ${b}`));

test("report 1 carries translation as three int16 LE scaled by the full scale", () => {
  const state = newSpaceMouseState();
  assert.ok(parseSpaceMouseReport(state, 1, bytes(report("translation")), 350));
  close(state.translation, [1, -0.5, 0]);
  close(state.rotation, [0, 0, 0]);
});

test("report 2 carries rotation; values beyond full scale clamp to [-1, 1]", () => {
  const state = newSpaceMouseState();
  parseSpaceMouseReport(state, 2, bytes(report("rotation")), 350);
  close(state.rotation, [-1, 0.1, 1]);
});

test("a 12-byte report 1 carries all six axes", () => {
  const r = report("six_axes");
  const state = newSpaceMouseState();
  parseSpaceMouseReport(state, 1, bytes(r), 100);
  close(state.translation, r.raw.slice(0, 3).map((v) => v / 100));
  close(state.rotation, r.raw.slice(3).map((v) => v / 100));
});

test("report 3 is the button bitmask; unknown report ids are ignored", () => {
  const state = newSpaceMouseState();
  parseSpaceMouseReport(state, 3, bytes(report("buttons_both")));
  assert.equal(state.buttons, 3);
  parseSpaceMouseReport(state, 3, bytes(report("buttons_left")));
  assert.equal(state.buttons, 1);
  assert.equal(parseSpaceMouseReport(state, 23, bytes(report("unknown_id"))), false);
  assert.equal(state.reports, 2);
});

test("the parser accepts a DataView, as WebHID's inputreport event delivers", () => {
  const b = bytes(report("translation"));
  const state = newSpaceMouseState();
  parseSpaceMouseReport(state, 1, new DataView(b.buffer, b.byteOffset, b.byteLength), 350);
  close(state.translation, [1, -0.5, 0]);
});

test("SpaceMouse frame maps to the robot frame: pull = +x, right = +y, push down = -z", () => {
  const state = newSpaceMouseState();
  state.translation = [0.2, 0.5, 0.8]; // HID: right, toward the user, down
  state.rotation = [0.1, 0.3, -0.4];
  const { twist } = spaceMouseCommand(state);
  close(twist, [0.5, 0.2, -0.8, 0.3, 0.1, 0.4]);
});

test("SpaceMouse buttons: left closes, right opens, both or none leave the gripper to the policy", () => {
  const state = newSpaceMouseState();
  state.buttons = 1;
  assert.deepEqual([spaceMouseCommand(state).gripper, spaceMouseCommand(state).gripperActive], [1, true]);
  state.buttons = 2;
  assert.deepEqual([spaceMouseCommand(state).gripper, spaceMouseCommand(state).gripperActive], [-1, true]);
  state.buttons = 3;
  assert.equal(spaceMouseCommand(state).gripperActive, false);
});

test("keyboard: held keys, auto-repeat ignored, key-up releases, clear forgets all", () => {
  const kb = new KeyboardState();
  assert.equal(kb.keyDown("KeyW"), true);
  assert.equal(kb.keyDown("KeyW", true), true); // repeat: ours, but no state change
  kb.keyDown("KeyR");
  close(kb.command(1).twist, [-1, 0, 1, 0, 0, 0]);
  kb.keyUp("KeyW");
  close(kb.command(1).twist, [0, 0, 1, 0, 0, 0]);
  kb.keyDown("KeyF"); // opposite keys cancel
  close(kb.command(1).twist, [0, 0, 0, 0, 0, 0]);
  kb.clear();
  assert.equal(kb.active, false);
  assert.equal(kb.keyDown("KeyQ"), false); // not ours: the page keeps the default action
});

test("a repeat without a key-down first does not start motion", () => {
  const kb = new KeyboardState();
  kb.keyDown("KeyD", true);
  assert.equal(kb.active, false);
});

test("every axis has a key pair, and the gripper keys are held controls", () => {
  const kb = new KeyboardState();
  for (let axis = 0; axis < 6; axis++) {
    const codes = Object.entries(KEY_BINDINGS).filter(([, [a]]) => a === axis);
    assert.equal(codes.length, 2, `axis ${axis}`);
    for (const [code, [, sign]] of codes) {
      kb.clear();
      kb.keyDown(code);
      const expected = [0, 0, 0, 0, 0, 0];
      expected[axis] = 0.6 * sign;
      close(kb.command(0.6).twist, expected);
    }
  }
  kb.clear();
  kb.keyDown("Space");
  assert.deepEqual(kb.command(), { twist: [0, 0, 0, 0, 0, 0], gripper: 1, gripperActive: true });
  kb.keyUp("Space");
  kb.keyDown("KeyB");
  assert.equal(kb.command().gripper, -1);
  kb.keyUp("KeyB");
  assert.equal(kb.command().gripperActive, false);
});

test("deadzone zeroes small values and rescales the rest continuously", () => {
  assert.equal(applyDeadzone(0.05, 0.1), 0);
  assert.equal(applyDeadzone(-0.1, 0.1), 0);
  assert.ok(Math.abs(applyDeadzone(0.55, 0.1) - 0.5) < 1e-12);
  assert.equal(applyDeadzone(-1, 0.1), -1);
  assert.ok(applyDeadzone(0.1000001, 0.1) < 1e-5);
  assert.equal(applyDeadzone(0.3, 0), 0.3);
});

test("shapeTwist applies deadzone then per-axis sensitivity, clamped", () => {
  const settings = normaliseSettings({ deadzone: 0.1, sensitivity: [1, 0.5, 2, 0, 1, 1] });
  close(shapeTwist([0.55, 0.55, 0.55, 1, 0.05, -1], settings), [0.5, 0.25, 1, 0, 0, -1]);
});

test("combineTwists sums sources and clamps", () => {
  close(combineTwists([[0.7, 0, 0, 0, 0, -1], [0.7, 0.2, 0, 0, 0, -1]]), [1, 0.2, 0, 0, 0, -1]);
});

test("settings from storage are validated; bad values fall back to defaults", () => {
  assert.deepEqual(normaliseSettings(null), { ...DEFAULT_SETTINGS, sensitivity: [...DEFAULT_SETTINGS.sensitivity] });
  const s = normaliseSettings({ deadzone: 5, sensitivity: [2, "x", -1, 1, 1, 1], spacemouseFullScale: 500 });
  assert.equal(s.deadzone, DEFAULT_SETTINGS.deadzone);
  assert.deepEqual(s.sensitivity, [2, 1, 1, 1, 1, 1]);
  assert.equal(s.spacemouseFullScale, 500);
});

test("gamepad standard mapping: stick up moves away (-x), triggers move z, A closes", () => {
  const buttons = Array.from({ length: 17 }, () => ({ value: 0, pressed: false }));
  buttons[7] = { value: 0.5, pressed: true };
  buttons[0] = { value: 1, pressed: true };
  const cmd = gamepadCommand([0.25, -1, 0, 0.5], buttons);
  close(cmd.twist, [-1, 0.25, 0.5, 0, 0.5, 0]);
  assert.equal(cmd.gripper, 1);
  assert.equal(cmd.gripperActive, true);
  assert.equal(gamepadCommand([], []).gripperActive, false);
});
