import assert from "node:assert/strict";
import test from "node:test";

import {
  cameraBadge,
  CameraStreamState,
  HEADER_BYTES,
  parseCameraFrame,
  STALL_MS,
} from "../../web_client/static/js/cameras.js";

/** A frame message as server/lab/camera_stream.py pack_frame writes it. */
function frameMessage({ slot = 0, index = 7, seq = 3, ageMs = 42.5, width = 128, height = 96, encodeMs = 0.25, jpeg = [0xff, 0xd8, 1, 2] } = {}) {
  const buffer = new ArrayBuffer(HEADER_BYTES + jpeg.length);
  const view = new DataView(buffer);
  view.setUint8(0, 1);
  view.setUint8(1, slot);
  view.setUint16(2, HEADER_BYTES, true);
  view.setUint32(4, index, true);
  view.setUint32(8, seq, true);
  view.setFloat32(12, ageMs, true);
  view.setUint16(16, width, true);
  view.setUint16(18, height, true);
  view.setFloat32(20, encodeMs, true);
  new Uint8Array(buffer, HEADER_BYTES).set(jpeg);
  return buffer;
}

const hello = { type: "hello", cameras: ["external", "wrist"], stale_limit_s: 0.1, max_fps: 15 };
const status = (entries) => ({ type: "status", cameras: entries });

test("frame headers parse as the server packs them, bad ones are refused", () => {
  const header = parseCameraFrame(frameMessage({ slot: 1, index: 2 ** 32 - 1, seq: 9, ageMs: 12.5 }));
  assert.deepEqual(
    { slot: header.slot, index: header.index, seq: header.seq, ageMs: header.ageMs, width: header.width, height: header.height },
    { slot: 1, index: 2 ** 32 - 1, seq: 9, ageMs: 12.5, width: 128, height: 96 },
  );
  assert.deepEqual([...header.jpeg], [0xff, 0xd8, 1, 2]);
  assert.throws(() => parseCameraFrame(new ArrayBuffer(10)), /at least/);
  const wrong = frameMessage();
  new DataView(wrong).setUint8(0, 2);
  assert.throws(() => parseCameraFrame(wrong), /version 2/);
  const long = frameMessage();
  new DataView(long).setUint16(2, 4000, true);
  assert.throws(() => parseCameraFrame(long), /4000 bytes/);
});

test("a live camera shows the age of the frame on screen, growing until the next one", () => {
  const state = new CameraStreamState();
  state.hello(hello);
  assert.equal(cameraBadge(state.views.get("wrist"), 0, true).kind, "waiting");
  state.frame(parseCameraFrame(frameMessage({ slot: 1, index: 5, ageMs: 30 })), 1000);
  assert.deepEqual(cameraBadge(state.views.get("wrist"), 1000, true), { kind: "live", text: "30 ms", detail: "" });
  assert.equal(cameraBadge(state.views.get("wrist"), 1040, true).text, "70 ms");
  assert.equal(state.views.get("wrist").index, 5);
  assert.equal(cameraBadge(state.views.get("external"), 1000, true).kind, "waiting");
});

test("the station's word makes a camera stale (with its age) or lost; frames bring it back", () => {
  const state = new CameraStreamState();
  state.hello(hello);
  state.frame(parseCameraFrame(frameMessage({ slot: 0, ageMs: 20 })), 0);
  state.status(status([{ name: "external", kind: "stale", state: "streaming", reason: "", age_s: 0.5 }]), 100);
  const stale = cameraBadge(state.views.get("external"), 400, true);
  assert.deepEqual([stale.kind, stale.text], ["stale", "STALE 0.8 s"]); // 0.5 s then, 0.3 s since
  state.status(status([{ name: "external", kind: "lost", state: "failed", reason: "unplugged", age_s: 2 }]), 500);
  assert.deepEqual(cameraBadge(state.views.get("external"), 500, true), { kind: "lost", text: "LOST", detail: "unplugged" });
  state.frame(parseCameraFrame(frameMessage({ slot: 0, index: 8, ageMs: 25 })), 600); // streaming again
  assert.equal(cameraBadge(state.views.get("external"), 600, true).kind, "live");
  state.frame(parseCameraFrame(frameMessage({ slot: 0, index: 9, ageMs: 400 })), 700); // a lagging camera
  assert.equal(cameraBadge(state.views.get("external"), 700, true).kind, "stale");
});

test("silence about a camera for STALL_MS shows it stale; a lost link shows every camera lost", () => {
  const state = new CameraStreamState();
  state.hello(hello);
  state.frame(parseCameraFrame(frameMessage({ slot: 0, ageMs: 20 })), 0);
  assert.equal(cameraBadge(state.views.get("external"), STALL_MS - 1, true).kind, "live");
  const stalled = cameraBadge(state.views.get("external"), STALL_MS + 500, true);
  assert.deepEqual([stalled.kind, stalled.text], ["stale", "STALE 1.5 s"]);
  assert.equal(cameraBadge(state.views.get("external"), 10, false).kind, "lost");
});

test("unknown cameras and slots are ignored; a new hello starts over; the rate counts arrivals", () => {
  const state = new CameraStreamState();
  state.hello(hello);
  assert.equal(state.frame(parseCameraFrame(frameMessage({ slot: 5 })), 0), null);
  state.status(status([{ name: "nope", kind: "live", age_s: 0 }, { name: "wrist", kind: "bogus", age_s: "x" }]), 0);
  assert.equal(state.views.get("wrist").kind, "lost"); // an unknown kind is not shown as live
  assert.equal(state.views.get("wrist").ageS, null);
  for (let i = 0; i < 30; i++) state.frame(parseCameraFrame(frameMessage({ slot: 0, index: i })), i * 100);
  assert.equal(state.rateHz("external", 2900), 10.5); // 21 arrivals in the last 2 s
  state.hello({ ...hello, cameras: ["external"] });
  assert.equal(state.views.get("external").frames, 0);
  assert.equal(state.views.has("wrist"), false);
});
