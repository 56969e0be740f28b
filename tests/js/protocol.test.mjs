import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import test from "node:test";

import {
  decodeFrame,
  encodeOperatorCommand,
  encodeOperatorInput,
  OPERATOR_ACTIONS,
  PROTOCOL_VERSION,
  ProtocolError,
} from "../../web_client/static/js/protocol.js";
import { encode } from "../../web_client/static/js/msgpack.js";

const fixtures = JSON.parse(readFileSync(new URL("./fixtures/protocol_frames.json", import.meta.url)));
const hex = (bytes) => Buffer.from(bytes).toString("hex");
const unhex = (s) => new Uint8Array(Buffer.from(s, "hex"));

test("the page speaks the Python protocol's version", () => {
  assert.equal(PROTOCOL_VERSION, fixtures.protocol_version);
});

test("OperatorInput bytes equal server.core.protocol.encode's", () => {
  assert.ok(fixtures.operator_input.length >= 4);
  for (const { args, hex: expected } of fixtures.operator_input) {
    const bytes = encodeOperatorInput({
      seq: args.seq,
      twist: args.twist,
      gripper: args.gripper ?? 0,
      gripperActive: args.gripper_active ?? false,
      clientTimeMs: args.client_time_ms ?? 0,
    });
    assert.equal(hex(bytes), expected, `seq ${args.seq}`);
  }
});

test("OperatorCommand bytes equal server.core.protocol.encode's for every action", () => {
  assert.deepEqual(fixtures.operator_command.map((c) => c.action), [...OPERATOR_ACTIONS]);
  for (const { action, client_time_ms: t, hex: expected } of fixtures.operator_command) {
    assert.equal(hex(encodeOperatorCommand(action, t)), expected, action);
  }
});

test("out-of-range or malformed operator input is refused before sending", () => {
  const ok = { seq: 0, twist: [0, 0, 0, 0, 0, 0] };
  assert.throws(() => encodeOperatorInput({ ...ok, twist: [1.01, 0, 0, 0, 0, 0] }), ProtocolError);
  assert.throws(() => encodeOperatorInput({ ...ok, twist: [NaN, 0, 0, 0, 0, 0] }), ProtocolError);
  assert.throws(() => encodeOperatorInput({ ...ok, twist: [0, 0, 0] }), ProtocolError);
  assert.throws(() => encodeOperatorInput({ ...ok, gripper: -2 }), ProtocolError);
  assert.throws(() => encodeOperatorInput({ ...ok, seq: -1 }), ProtocolError);
  assert.throws(() => encodeOperatorCommand("explode"), ProtocolError);
});

test("decodeFrame reads the Python StateSnapshot and ErrorMessage", () => {
  const state = decodeFrame(unhex(fixtures.state.hex));
  assert.equal(state.type, "state");
  assert.deepEqual(state.group_names, ["xy", "z", "rot"]);
  assert.deepEqual(state.alpha, [0.25, 1.0, 0.999]);
  assert.deepEqual(state.intervening, [true, false, false]);
  assert.equal(state.you_control, true);
  assert.equal(state.last_input_seq, 99);
  assert.equal(state.server_time_ms, 1765576800000.5);
  const error = decodeFrame(unhex(fixtures.error.hex));
  assert.equal(error.code, "unauthorized");
});

test("decodeFrame refuses wrong versions, non-maps and inconsistent snapshots", () => {
  assert.throws(() => decodeFrame(encode({ type: "state", v: 2 })), ProtocolError);
  assert.throws(() => decodeFrame(encode([1, 2])), ProtocolError);
  assert.throws(() => decodeFrame(new Uint8Array([0xc1])), ProtocolError);
  const state = decodeFrame(unhex(fixtures.state.hex));
  const broken = { ...state, alpha: [1, 1] };
  assert.throws(() => decodeFrame(encode(broken)), ProtocolError);
});
