import assert from "node:assert/strict";
import test from "node:test";

import { absoluteLink, expiresText, successSeries } from "../../web_client/static/js/staff_data.js";

test("success per round: one series per lineage, ordered, unevaluated rounds skipped", () => {
  const lineages = [{ id: 1, mode: "blendagger", training_target: "blended" }, { id: 2, mode: "hg_dagger", training_target: "human" }];
  const rounds = {
    1: [{ index: 1, evaluation: { success_rate: 0.6 } }, { index: 0, evaluation: { success_rate: 0.2 } }, { index: 2, evaluation: null }],
    2: [],
  };
  assert.deepEqual(successSeries(lineages, rounds), [
    { label: "blendagger", points: [[0, 0.2], [1, 0.6]] },
    { label: "hg_dagger (human)", points: [] },
  ]);
});

test("operator links become absolute; expiry reads in minutes", () => {
  assert.equal(absoluteLink("/?token=abc", "http://127.0.0.1:8080"), "http://127.0.0.1:8080/?token=abc");
  const now = Date.parse("2026-01-01T00:00:00Z");
  assert.equal(expiresText("2026-01-01T00:30:00", now), "in 30 min");
  assert.equal(expiresText("2026-01-01T03:00:00+00:00", now), "in 3.0 h");
  assert.equal(expiresText("2025-12-31T23:00:00Z", now), "expired");
});
