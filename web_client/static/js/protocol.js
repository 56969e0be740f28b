// The operator-facing half of server/core/protocol.py, for the browser.
//
// Frames are msgpack maps {"type", "v", <fields in dataclass order>}; encodings here are byte
// for byte what `server.core.protocol.encode` produces (tests/js/test_protocol.mjs checks fixtures
// written by tests/js/make_fixtures.py). Operator messages carry plain lists, no ndarrays.

import { decode, encode, f64 } from "./msgpack.js";

export const PROTOCOL_VERSION = 1;
export const OPERATOR_ACTIONS = Object.freeze(["claim", "release", "start_episode", "stop_episode", "ping"]);

export class ProtocolError extends Error {}

function checkUnit(name, value) {
  if (!Number.isFinite(value) || value < -1 || value > 1) {
    throw new ProtocolError(`operator ${name} = ${value} is outside [-1, 1]`);
  }
}

/**
 * OperatorInput frame. twist: 6 numbers (x, y, z, roll, pitch, yaw) in [-1, 1];
 * gripper in [-1, 1] (-1 open, +1 closed); clientTimeMs: epoch milliseconds.
 */
export function encodeOperatorInput({ seq, twist, gripper = 0, gripperActive = false, clientTimeMs = 0 }) {
  if (!Number.isSafeInteger(seq) || seq < 0) throw new ProtocolError("seq must be a non-negative integer");
  if (twist.length !== 6) throw new ProtocolError(`twist must have 6 values, got ${twist.length}`);
  "xyzRPY".split("").forEach((name, i) => checkUnit(name, twist[i]));
  checkUnit("gripper", gripper);
  return encode({
    type: "operator_input",
    v: PROTOCOL_VERSION,
    seq,
    twist: Array.from(twist, (x) => f64(x)),
    gripper: f64(gripper),
    gripper_active: Boolean(gripperActive),
    client_time_ms: f64(clientTimeMs),
  });
}

/** OperatorCommand frame; action is one of OPERATOR_ACTIONS. */
export function encodeOperatorCommand(action, clientTimeMs = 0) {
  if (!OPERATOR_ACTIONS.includes(action)) {
    throw new ProtocolError(`unknown operator action ${action}; valid: ${OPERATOR_ACTIONS.join(", ")}`);
  }
  return encode({ type: "operator_command", v: PROTOCOL_VERSION, action, client_time_ms: f64(clientTimeMs) });
}

/**
 * OperatorLinkReport frame: this page's link and load, for the station's clock offset and the
 * staff console (server/station/link_quality.py). Times in ms, all >= 0; viewLevel an integer.
 */
export function encodeLinkReport({ clientTimeMs, rttMs = 0, rttMinMs = 0, frameDelayMs = 0, eventLoopLagMs = 0, viewLevel = 0 }) {
  const checked = [["rttMs", rttMs], ["rttMinMs", rttMinMs], ["frameDelayMs", frameDelayMs], ["eventLoopLagMs", eventLoopLagMs]];
  for (const [name, v] of checked) {
    if (!Number.isFinite(v) || v < 0) throw new ProtocolError(`${name} must be a finite number >= 0, got ${v}`);
  }
  if (!Number.isInteger(viewLevel) || viewLevel < 0 || viewLevel > 9) throw new ProtocolError(`viewLevel ${viewLevel} not in [0, 9]`);
  return encode({
    type: "link_report",
    v: PROTOCOL_VERSION,
    client_time_ms: f64(clientTimeMs),
    rtt_ms: f64(rttMs),
    rtt_min_ms: f64(rttMinMs),
    frame_delay_ms: f64(frameDelayMs),
    event_loop_lag_ms: f64(eventLoopLagMs),
    view_level: viewLevel,
  });
}

/** Decode a server frame into a plain object with `type`; throws ProtocolError if malformed. */
export function decodeFrame(data) {
  let payload;
  try {
    payload = decode(data);
  } catch (err) {
    throw new ProtocolError(`not a msgpack frame: ${err.message}`);
  }
  if (payload === null || typeof payload !== "object" || Array.isArray(payload)) {
    throw new ProtocolError("a frame must be a map");
  }
  if (payload.v !== PROTOCOL_VERSION) {
    throw new ProtocolError(`protocol version ${payload.v}; this page speaks ${PROTOCOL_VERSION}`);
  }
  if (typeof payload.type !== "string") throw new ProtocolError("frame without a type");
  if (payload.type === "state") checkSnapshot(payload);
  return payload;
}

const SNAPSHOT_LISTS = ["group_names", "alpha", "alpha_target", "similarity", "magnitude", "intervening"];

function checkSnapshot(s) {
  for (const key of SNAPSHOT_LISTS) {
    if (!Array.isArray(s[key])) throw new ProtocolError(`state.${key} must be a list`);
  }
  const n = s.group_names.length;
  for (const key of SNAPSHOT_LISTS) {
    if (s[key].length !== n) throw new ProtocolError(`state.${key} must have ${n} items`);
  }
}
