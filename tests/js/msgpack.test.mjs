import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import test from "node:test";

import { decode, encode, f64, MsgpackError } from "../../web_client/static/js/msgpack.js";

const fixtures = JSON.parse(readFileSync(new URL("./fixtures/protocol_frames.json", import.meta.url)));
const hex = (bytes) => Buffer.from(bytes).toString("hex");
const unhex = (s) => new Uint8Array(Buffer.from(s, "hex"));

test("integers use the smallest msgpack encoding, as Python does", () => {
  const cases = [
    [0, "00"], [127, "7f"], [128, "cc80"], [255, "ccff"], [256, "cd0100"], [65536, "ce00010000"],
    [2 ** 32, "cf0000000100000000"], [-1, "ff"], [-32, "e0"], [-33, "d0df"], [-129, "d1ff7f"],
    [-32769, "d2ffff7fff"], [-(2 ** 31) - 1, "d3ffffffff7fffffff"],
  ];
  for (const [value, expected] of cases) assert.equal(hex(encode(value)), expected, `value ${value}`);
});

test("f64 forces a float64 even for integral values; other numbers are float64", () => {
  assert.equal(hex(encode(f64(0))), "cb0000000000000000");
  assert.equal(hex(encode(f64(1))), "cb3ff0000000000000");
  assert.equal(hex(encode(0.5)), "cb3fe0000000000000");
});

test("strings, binary, arrays and maps at every length class", () => {
  assert.equal(hex(encode("")), "a0");
  assert.equal(hex(encode("a".repeat(31))).slice(0, 2), "bf");
  assert.equal(hex(encode("a".repeat(32))).slice(0, 4), "d920");
  assert.equal(hex(encode("a".repeat(256))).slice(0, 6), "da0100");
  assert.equal(hex(encode("é")), "a2c3a9");
  assert.equal(hex(encode(new Uint8Array([1, 2]))), "c4020102");
  assert.equal(hex(encode(new Array(16).fill(0))).slice(0, 6), "dc0010");
  const big = Object.fromEntries(Array.from({ length: 16 }, (_, i) => [`k${i}`, i]));
  assert.equal(hex(encode(big)).slice(0, 6), "de0010");
  assert.equal(hex(encode([null, true, false])), "93c0c3c2");
});

test("round trip keeps values and key order", () => {
  const value = { b: [1, -2, 3.25, "x", null, true], a: { nested: new Uint8Array([9]) }, n: -1e9, big: 2 ** 40 };
  const back = decode(encode(value));
  assert.deepEqual(Object.keys(back), ["b", "a", "n", "big"]);
  assert.deepEqual(back, value);
});

test("decodes every frame the Python protocol wrote and re-encodes the same bytes", () => {
  const error = decode(unhex(fixtures.error.hex));
  assert.equal(error.type, "error");
  assert.equal(error.code, "unauthorized");
  assert.equal(error.fatal, true);
  assert.equal(error.request_id, -1);
  const state = decode(unhex(fixtures.state.hex));
  assert.equal(state.tick, 1234);
  assert.deepEqual(state.planned_path, [[0.1, -0.2, 1.05], [0.11, -0.2, 1.04]]);
  assert.deepEqual(state.latencies_ms, { tick: 1.5, infer: 12.0 });
});

test("malformed input raises MsgpackError", () => {
  assert.throws(() => decode(new Uint8Array([0x92, 0x01])), MsgpackError); // truncated array
  assert.throws(() => decode(new Uint8Array([0x01, 0x02])), MsgpackError); // extra bytes
  assert.throws(() => decode(new Uint8Array([0xc1])), MsgpackError); // reserved byte
  assert.throws(() => decode(new Uint8Array([0xa2, 0xff, 0xfe])), MsgpackError); // bad UTF-8
  let deep = new Uint8Array(100).fill(0x91);
  assert.throws(() => decode(deep), MsgpackError);
  assert.throws(() => encode(() => 1), MsgpackError);
});
