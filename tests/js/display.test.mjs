import assert from "node:assert/strict";
import test from "node:test";

import { AlphaHistory } from "../../web_client/static/js/display.js";
import { LinkQuality } from "../../web_client/static/js/connection.js";

test("alpha history keeps a sliding window and finds intervention spans", () => {
  const h = new AlphaHistory(30);
  for (let i = 0; i <= 40 * 30; i++) {
    const t = i / 30;
    const intervening = (t >= 12 && t < 15) || t >= 39;
    h.push(t, [intervening ? 0.2 : 1, 1, 1], [intervening, false, false]);
  }
  assert.ok(h.samples[0].t >= 10 - 1e-9);
  assert.ok(Math.abs(h.samples.at(-1).t - 40) < 1e-9);
  const spans = h.interventionSpans();
  assert.equal(spans.length, 2);
  assert.ok(Math.abs(spans[0][0] - 12) < 0.05 && Math.abs(spans[0][1] - 15) < 0.05);
  assert.ok(Math.abs(spans[1][1] - 40) < 1e-9);
});

test("alpha history restarts when the station clock goes back", () => {
  const h = new AlphaHistory(30);
  h.push(100, [1], [false]);
  h.push(1, [1], [false]);
  assert.equal(h.samples.length, 1);
});

test("link quality counts missing ticks, measures input echo and ping round trips", () => {
  const q = new LinkQuality();
  q.inputSent(5, 1000);
  q.snapshot(10, 5, 1012);
  q.snapshot(11, 5, 1040); // already matched: no second sample
  q.snapshot(14, 5, 1100); // ticks 12 and 13 missing
  assert.equal(q.droppedTicks, 2);
  assert.deepEqual(q.inputEchoMs, [12]);
  assert.equal(q.medianInputEchoMs, 12);
  assert.equal(q.medianRttMs, null);
  q.addRtt(3);
  q.addRtt(-1); // clock trouble: ignored
  assert.equal(q.medianRttMs, 3);
  assert.equal(q.dropFraction, 2 / 5);
});

test("the server's pong ack gives back the ping's client time", async () => {
  const { pongTimeMs } = await import("../../web_client/static/js/connection.js");
  assert.equal(pongTimeMs({ type: "ack", detail: "pong 1765576800123.25" }), 1765576800123.25);
  assert.equal(pongTimeMs({ type: "ack", detail: "lease claimed" }), null);
  assert.equal(pongTimeMs({ type: "ack", detail: "pong 0.0" }), null);
});

test("hold banner: e-stop, deadman, worker lost, idle, none", async () => {
  const { holdBanner } = await import("../../web_client/static/js/display.js");
  const base = { holding: false, hold_reason: "", episode_state: "running", deadman_tripped: false };
  assert.equal(holdBanner(base), null);
  assert.equal(holdBanner({ ...base, episode_state: "estopped", holding: true }).kind, "estop");
  assert.equal(holdBanner({ ...base, deadman_tripped: true, hold_reason: "deadman: no operator input for 250 ms" }).kind, "deadman");
  assert.equal(holdBanner({ ...base, holding: true, hold_reason: "policy worker unreachable" }).kind, "worker");
  assert.equal(holdBanner({ ...base, holding: true, episode_state: "idle", hold_reason: "no episode running" }).kind, "idle");
  assert.equal(holdBanner({ ...base, holding: true, hold_reason: "adapter fault" }).kind, "hold");
  const failing = { ...base, holding: true, episode_state: "idle", recorder_error: "disk full (ENOSPC)" };
  assert.equal(holdBanner(failing).kind, "recorder");
  assert.match(holdBanner(failing).text, /ENOSPC/);
  assert.equal(holdBanner({ ...failing, episode_state: "estopped" }).kind, "estop");
  const stale = { ...base, holding: true, hold_reason: "camera wrist is stale", camera_error: "camera wrist is stale", stale_cameras: ["wrist"] };
  assert.equal(holdBanner(stale).kind, "camera");
  assert.match(holdBanner(stale).title, /ROBOT HOLDING/);
  assert.equal(holdBanner({ ...stale, episode_state: "idle" }).title, "CAMERA STALE");
  assert.equal(holdBanner({ ...stale, recorder_error: "ENOSPC" }).kind, "recorder");
});

test("a policy caveat is shown as its own notice", async () => {
  const { policyWarning } = await import("../../web_client/static/js/display.js");
  assert.equal(policyWarning({}), null);
  assert.equal(policyWarning({ policy_warning: "" }), null);
  assert.equal(policyWarning({ policy_warning: "   " }), null);
  assert.equal(policyWarning({ policy_warning: 3 }), null);
  assert.equal(policyWarning({ policy_warning: " confidence fixed at C = 1 " }), "confidence fixed at C = 1");
});

test("chart axis steps are round numbers", async () => {
  const { niceStep } = await import("../../web_client/static/js/display.js");
  assert.equal(niceStep(30), 10);
  assert.equal(niceStep(1.1), 0.5);
  assert.equal(niceStep(100), 50);
  assert.equal(niceStep(7), 2);
});
