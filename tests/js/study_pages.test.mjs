import assert from "node:assert/strict";
import test from "node:test";

import { buildAnswers, pairKey, specItems, tlxScores } from "../../web_client/static/js/questionnaire.js";
import { linkToken, ParticipantApi, ParticipantApiError } from "../../web_client/static/js/participant_api.js";
import { linkRow, liveSummary, studyBody } from "../../web_client/static/js/study_console.js";

const SUBSCALES = ["mental", "physical", "temporal", "performance", "effort", "frustration"];
const PAIRS = SUBSCALES.flatMap((a, i) => SUBSCALES.slice(i + 1).map((b) => [a, b]));

const SPEC = {
  tlx: {
    subscales: SUBSCALES.map((id) => ({ id, name: id, question: "?", low: "Very Low", high: "Very High" })),
    min: 0,
    max: 100,
    step: 5,
    pairs: PAIRS,
  },
  likert: [
    {
      id: "helped",
      name: "The robot helped",
      items: [1, 2, 3].map((k) => ({ id: `helped_${k}`, text: `item ${k}`, reverse: k === 3 })),
      min: 1,
      max: 7,
      low_anchor: "Strongly disagree",
      high_anchor: "Strongly agree",
    },
  ],
  items: [{ id: "trust", text: "I trusted it", min: 1, max: 7, low_anchor: "no", high_anchor: "yes", reverse: false }],
};

function fullState() {
  const ratings = { mental: 60, physical: 20, temporal: 40, performance: 30, effort: 50, frustration: 10 };
  // mental wins all 5 of its pairs, physical none; the rest: the first of the pair wins
  const chosen = Object.fromEntries(PAIRS.map((p) => [pairKey(p), p.includes("mental") ? "mental" : p[0] === "physical" ? p[1] : p[0]]));
  return { ratings, chosen, likert: { helped_1: 6, helped_2: 5, helped_3: 2 }, items: { trust: 4 } };
}

test("the spec has the 15 pairwise comparisons and every item", () => {
  const need = specItems(SPEC);
  assert.equal(need.pairs.length, 15);
  assert.deepEqual(need.likert, ["helped_1", "helped_2", "helped_3"]);
  assert.deepEqual(need.items, ["trust"]);
});

test("answers are the QuestionnaireAnswers body; weighted TLX as Hart and Staveland define it", () => {
  const answers = buildAnswers(SPEC, fullState());
  assert.equal(answers.tlx.pairwise.length, 15);
  assert.deepEqual(answers.tlx.pairwise[0], { pair: ["mental", "physical"], chosen: "mental" });
  assert.deepEqual(answers.likert, { helped_1: 6, helped_2: 5, helped_3: 2 });
  assert.deepEqual(answers.items, { trust: 4 });
  const { weighted, raw, weights } = tlxScores(answers);
  assert.equal(Object.values(weights).reduce((a, b) => a + b, 0), 15);
  assert.equal(weights.mental, 5);
  assert.equal(weights.physical, 0);
  const expected = SUBSCALES.reduce((acc, id) => acc + weights[id] * answers.tlx.ratings[id], 0) / 15;
  assert.equal(weighted, expected);
  assert.equal(raw, (60 + 20 + 40 + 30 + 50 + 10) / 6);
});

test("missing or out-of-range answers are refused with what is missing", () => {
  const state = fullState();
  delete state.ratings.effort;
  assert.throws(() => buildAnswers(SPEC, state), /rate "effort"/);
  const s2 = fullState();
  s2.ratings.mental = 140;
  assert.throws(() => buildAnswers(SPEC, s2), /between 0 and 100/);
  const s3 = fullState();
  delete s3.chosen["temporal|effort"];
  assert.throws(() => buildAnswers(SPEC, s3), /choose one of temporal \/ effort/);
  const s4 = fullState();
  s4.likert.helped_2 = 8;
  assert.throws(() => buildAnswers(SPEC, s4), /answer "item 2"/);
  const s5 = fullState();
  s5.chosen["mental|physical"] = "effort"; // not one of the pair
  assert.throws(() => buildAnswers(SPEC, s5), /choose one of mental \/ physical/);
});

test("the participant link's token comes from its path", () => {
  assert.equal(linkToken("/study/abc%2Bdef"), "abc+def");
  assert.equal(linkToken("/participant.html", "?token=t1"), "t1");
  assert.equal(linkToken("/participant.html"), "");
});

test("the participant API sends the bearer token and surfaces 'station busy'", async () => {
  const calls = [];
  const fetchImpl = async (url, init) => {
    calls.push([url, init]);
    return {
      ok: false,
      status: 409,
      statusText: "Conflict",
      json: async () => ({ detail: { code: "station_busy", message: "The robot is in use", retry_after_s: 90 } }),
    };
  };
  const api = new ParticipantApi("tok", fetchImpl);
  await assert.rejects(api.session(), (err) => err instanceof ParticipantApiError && err.stationBusy && /in use/.test(err.message));
  assert.equal(calls[0][0], "/api/participant/session");
  assert.equal(calls[0][1].headers.Authorization, "Bearer tok");
  assert.equal(calls[0][1].method, "POST");
});

test("the console's link row marks late input and a paused view", () => {
  const base = { label: "P01", role: "operator", controller: true, rtt_ms: 3.2, frame_delay_ms: 5, event_loop_lag_ms: 1, view_level: 0, stale_inputs: 0, reports: 4 };
  assert.equal(linkRow({ ...base, input_age_ms: 12 }, 200).quality, "good");
  assert.equal(linkRow({ ...base, input_age_ms: 450 }, 200).quality, "poor");
  assert.equal(linkRow({ ...base, input_age_ms: 12, view_level: 3 }, 200).view, "paused");
  assert.equal(linkRow({ ...base, input_age_ms: null, rtt_ms: null, view_level: null, reports: 0 }, 200).quality, "unknown");
  assert.equal(linkRow({ ...base, input_age_ms: 5 }, 200).role, "operator, controls");
});

test("the study form becomes a StudyCreate body; bad values are named", () => {
  const form = {
    name: " pilot ", task: "lift", methods: "blendagger, hg_dagger", policies: "base", trialsPerSet: "3",
    devicePractice: true, teleopTrials: "2", practicePerMethod: "1", tlx: true, likert: ["helped", "bogus"],
    blinded: true, seed: "7", trialTimeoutS: "60", consentVersion: "v2", consentText: "I agree",
  };
  const body = studyBody(form);
  assert.equal(body.name, "pilot");
  assert.deepEqual(body.methods, ["blendagger", "hg_dagger"]);
  assert.deepEqual(body.policies, [{ label: "base", checkpoint_id: null }]);
  assert.deepEqual(body.questionnaire.likert_scales, ["helped"]);
  assert.equal(body.seed, 7);
  assert.throws(() => studyBody({ ...form, trialsPerSet: "0" }), /trials per set must be an integer in \[1, 50\]/);
  assert.throws(() => studyBody({ ...form, methods: " , " }), /at least one method/);
  const live = { participant: { pseudonym: "P01" }, set: { position: 4, kind: "trial", method: "blendagger", policy: "base", trials_done: 1, n_trials: 3 }, trial: { trial_index: 1, status: "running" }, mode: "blendagger", status: "active" };
  assert.match(liveSummary(live), /P01 · set 4 \(trial: blendagger, base\) 1\/3 · trial 1 running/);
});
