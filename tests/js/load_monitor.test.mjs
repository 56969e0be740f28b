import assert from "node:assert/strict";
import test from "node:test";

import {
  DegradationLadder,
  LADDER_DEFAULTS,
  LEVELS,
  LoadMonitor,
  loadNotice,
} from "../../web_client/static/js/load_monitor.js";
import { decode } from "../../web_client/static/js/msgpack.js";
import { encodeLinkReport, ProtocolError } from "../../web_client/static/js/protocol.js";

const PERIOD = 1000 / 60;

test("the monitor measures frame delay beyond the period and timer lag", () => {
  const m = new LoadMonitor({ windowMs: 1000, framePeriodMs: PERIOD });
  let t = 0;
  for (let i = 0; i < 30; i++) m.frame((t += PERIOD));
  assert.ok(m.stats(t).frameDelayMs < 1e-9);
  for (let i = 0; i < 10; i++) m.frame((t += PERIOD + 80)); // heavy frames: 80 ms late each
  assert.ok(Math.abs(m.stats(t).frameDelayMs - 80) < 1e-9);
  for (let i = 0; i < 5; i++) m.timer(t + 100 * i, t + 100 * i + 30);
  assert.equal(m.stats(t + 400).eventLoopLagMs, 30);
  // a frame loop that stopped entirely (a blocked main thread) counts as its gap
  assert.ok(m.stats(t + 500).frameDelayMs >= 500 - PERIOD - 1e-9);
  // the window forgets: late frames 2 s ago no longer count
  m.resetFrames();
  assert.equal(m.stats(t + 3000).frameDelayMs, 0);
  assert.equal(m.stats(t + 3000).eventLoopLagMs, 0);
});

test("the ladder steps down one level per overloaded second, to paused", () => {
  const ladder = new DegradationLadder();
  const levels = [];
  for (let t = 0; t <= 5000; t += 100) {
    ladder.update(120, t);
    levels.push(ladder.level);
  }
  assert.equal(ladder.step.name, "paused");
  assert.equal(ladder.changes, LEVELS.length - 1);
  assert.equal(levels[9], 0); // under degradeAfterMs: not yet
  assert.equal(levels[10], 1);
  assert.ok(loadNotice(ladder.level).includes("paused"));
  assert.equal(loadNotice(0), null);
});

test("hysteresis: load inside the band neither degrades nor restores", () => {
  const ladder = new DegradationLadder();
  for (let t = 0; t <= 1000; t += 100) ladder.update(200, t);
  assert.equal(ladder.level, 1);
  for (let t = 1100; t <= 60000; t += 100) ladder.update(30, t); // between restoreBelow and degradeAbove
  assert.equal(ladder.level, 1);
  for (let t = 60100; t <= 60100 + LADDER_DEFAULTS.restoreAfterMs; t += 100) ladder.update(2, t);
  assert.equal(ladder.level, 0);
  // single spikes shorter than degradeAfterMs do nothing
  for (let t = 80000; t < 80000 + 20000; t += 100) ladder.update(t % 900 === 0 ? 500 : 2, t);
  assert.equal(ladder.level, 0);
});

test("a step up that overloads again doubles the wait before the next try", () => {
  const o = LADDER_DEFAULTS;
  const ladder = new DegradationLadder();
  let t = 0;
  const run = (loadMs, ms) => {
    for (const end = t + ms; t < end; t += 100) ladder.update(loadMs, t);
  };
  run(200, 1100); // -> 1
  assert.equal(ladder.level, 1);
  run(2, o.restoreAfterMs + 100); // -> 0 (a step up)
  assert.equal(ladder.level, 0);
  run(200, 1100); // overloaded again -> 1, the wait doubles
  assert.equal(ladder.level, 1);
  assert.equal(ladder.restoreWaitMs, 2 * o.restoreAfterMs);
  run(2, o.restoreAfterMs + 100);
  assert.equal(ladder.level, 1, "the first wait is no longer enough");
  run(2, o.restoreAfterMs);
  assert.equal(ladder.level, 0);
  run(2, 2 * o.restoreAfterMs + 100); // held through a calm period: the wait is forgiven
  assert.equal(ladder.restoreWaitMs, o.restoreAfterMs);
});

test("a pinned level is kept until unpinned; bad options and levels are refused", () => {
  const ladder = new DegradationLadder();
  ladder.pin(0);
  for (let t = 0; t < 5000; t += 100) ladder.update(500, t);
  assert.equal(ladder.level, 0);
  ladder.unpin();
  for (let t = 5000; t < 6100; t += 100) ladder.update(500, t);
  assert.equal(ladder.level, 1);
  assert.throws(() => ladder.pin(7), /level must be an integer/);
  assert.throws(() => new DegradationLadder({ restoreBelowMs: 60 }), /hysteresis/);
});

test("a link report encodes as the Python protocol's link_report", () => {
  const bytes = encodeLinkReport({ clientTimeMs: 1.5e12, rttMs: 3, frameDelayMs: 40.5, eventLoopLagMs: 5, viewLevel: 2 });
  const map = decode(bytes);
  assert.deepEqual(Object.keys(map), ["type", "v", "client_time_ms", "rtt_ms", "rtt_min_ms", "frame_delay_ms", "event_loop_lag_ms", "view_level"]);
  assert.equal(map.type, "link_report");
  assert.equal(map.frame_delay_ms, 40.5);
  assert.equal(map.view_level, 2);
  assert.throws(() => encodeLinkReport({ clientTimeMs: 1, rttMs: -1 }), ProtocolError);
  assert.throws(() => encodeLinkReport({ clientTimeMs: 1, viewLevel: 1.5 }), ProtocolError);
});
