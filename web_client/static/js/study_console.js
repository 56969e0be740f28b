// The staff study console (issue 15, item 4), mounted on the staff page: create a study, add
// participants and hand out their links, watch the study live (participant, set, trial, alpha,
// camera, each operator page's link quality), pause and resume, discard a trial with a reason,
// export everything. REST contract: docs/user-study.md; link quality: GET /api/operator-links.
// The pure parts (the study body from the form, the rows) run in node's tests.

import { CameraPanel } from "./cameras.js";
import { updateAlphaBars } from "./display.js";

const LIVE_PERIOD_MS = 1000;
export const LIKERT_SCALES = Object.freeze(["knew_when", "willing", "helped", "smoothness"]);

const ms = (v) => (v === null || v === undefined ? "–" : `${Number(v).toFixed(0)} ms`);

/** One row of the link-quality table; `deadmanMs` marks an input age at or past the deadman. */
export function linkRow(link, deadmanMs) {
  const late = link.input_age_ms !== null && link.input_age_ms !== undefined && link.input_age_ms > deadmanMs;
  return {
    label: link.label,
    role: link.controller ? `${link.role}, controls` : link.role,
    rtt: ms(link.rtt_ms),
    inputAge: ms(link.input_age_ms),
    frameDelay: ms(link.frame_delay_ms),
    lag: ms(link.event_loop_lag_ms),
    view: link.view_level === null || link.view_level === undefined ? "–" : ["full", "reduced", "low", "paused"][link.view_level] || String(link.view_level),
    lateInputs: String(link.stale_inputs),
    quality: late || link.view_level >= 3 ? "poor" : link.view_level > 0 ? "degraded" : link.reports ? "good" : "unknown",
  };
}

/** The StudyCreate body from the form's raw values; throws with what is wrong. */
export function studyBody(form) {
  const list = (text) => text.split(",").map((x) => x.trim()).filter(Boolean);
  const methods = list(form.methods);
  if (methods.length === 0) throw new Error("name at least one method (comma-separated)");
  const labels = list(form.policies);
  if (labels.length === 0) throw new Error("name at least one policy label (comma-separated)");
  const int = (name, v, lo, hi) => {
    const n = Number(v);
    if (!Number.isInteger(n) || n < lo || n > hi) throw new Error(`${name} must be an integer in [${lo}, ${hi}]`);
    return n;
  };
  if (!form.name.trim()) throw new Error("the study needs a name");
  if (!form.consentText.trim()) throw new Error("the study needs a consent text");
  return {
    name: form.name.trim(),
    task: form.task.trim() || "lift",
    methods,
    policies: labels.map((label) => ({ label, checkpoint_id: null })),
    trials_per_set: int("trials per set", form.trialsPerSet, 1, 50),
    practice: {
      device_practice: Boolean(form.devicePractice),
      teleop_trials: int("teleop practice trials", form.teleopTrials, 0, 10),
      trials_per_method: int("practice trials per method", form.practicePerMethod, 0, 10),
    },
    questionnaire: { tlx: Boolean(form.tlx), likert_scales: LIKERT_SCALES.filter((s) => form.likert.includes(s)), items: [] },
    blinded: Boolean(form.blinded),
    seed: int("seed", form.seed, 0, 2 ** 32 - 1),
    trial_timeout_s: Number(form.trialTimeoutS),
    consent_text: form.consentText,
    consent_version: form.consentVersion.trim() || "v1",
  };
}

/** The live line: who, which set, which trial. */
export function liveSummary(live) {
  if (!live) return "–";
  const who = live.participant ? live.participant.pseudonym : live.station_holder || "nobody";
  const set = live.set ? `set ${live.set.position} (${live.set.kind}: ${live.set.method}, ${live.set.policy}) ${live.set.trials_done}/${live.set.n_trials}` : "no set";
  const trial = live.trial ? `trial ${live.trial.trial_index} ${live.trial.status}` : "no trial";
  return `${who} · ${set} · ${trial} · mode ${live.mode || "–"} · study ${live.status}`;
}

// ---------------------------------------------------------------------------- DOM glue

const TEMPLATE = `
<h2>User studies</h2>
<p id="study-error" class="error-text"></p>
<div class="study-grid">
  <div>
    <h3>Operator links: quality</h3>
    <table id="link-quality" class="list"><thead><tr><th>page</th><th>role</th><th>RTT</th><th>input age</th><th>frame delay</th><th>timer lag</th><th>view</th><th>late inputs</th><th>quality</th></tr></thead><tbody></tbody></table>
    <h3>Studies</h3>
    <table id="studies" class="list"><thead><tr><th>id</th><th>name</th><th>task</th><th>status</th><th>participants</th></tr></thead><tbody></tbody></table>
    <details id="study-create"><summary>New study…</summary>
      <form id="study-form" onsubmit="return false">
        <label>name <input name="name"></label> <label>task <input name="task" value="lift"></label>
        <label>methods <input name="methods" value="blendagger,hg_dagger"></label>
        <label>policies <input name="policies" value="base"></label>
        <label>trials per set <input name="trialsPerSet" type="number" value="3"></label>
        <label><input name="devicePractice" type="checkbox" checked> device practice</label>
        <label>teleop practice <input name="teleopTrials" type="number" value="2"></label>
        <label>practice per method <input name="practicePerMethod" type="number" value="2"></label>
        <label><input name="tlx" type="checkbox" checked> NASA-TLX</label>
        <span>Likert: ${LIKERT_SCALES.map((s) => `<label><input name="likert" value="${s}" type="checkbox" checked> ${s}</label>`).join(" ")}</span>
        <label><input name="blinded" type="checkbox" checked> blinded</label>
        <label>seed <input name="seed" type="number" value="0"></label>
        <label>trial timeout (s) <input name="trialTimeoutS" type="number" value="60"></label>
        <label>consent version <input name="consentVersion" value="v1"></label>
        <label class="block">consent text <textarea name="consentText" rows="3"></textarea></label>
        <button id="btn-study-create" type="button">Create study</button>
      </form>
    </details>
  </div>
  <div id="study-detail" hidden>
    <h3>Study <span id="study-title"></span>
      <button id="btn-study-pause" type="button">Pause</button><button id="btn-study-resume" type="button">Resume</button>
      <button id="btn-study-export" type="button">Export</button></h3>
    <p id="study-export" class="mono"></p>
    <p>Live: <b id="study-live">–</b></p>
    <div id="study-alpha"></div>
    <div id="study-cameras"></div>
    <form id="participant-form" onsubmit="return false">
      <label>pseudonym <input id="participant-pseudonym" placeholder="P01"></label>
      <button id="btn-participant-add" type="button">Add participant</button>
    </form>
    <p id="participant-link" class="mono"></p>
    <table id="participants" class="list"><thead><tr><th>pseudonym</th><th>row</th><th>step</th><th>set</th><th>trial</th><th></th></tr></thead><tbody></tbody></table>
    <h3>Trials</h3>
    <table id="study-trials" class="list"><thead><tr><th>id</th><th>participant</th><th>set</th><th>trial</th><th>method</th><th>status</th><th>success</th><th></th></tr></thead><tbody></tbody></table>
  </div>
</div>`;

function cells(values) {
  const tr = document.createElement("tr");
  for (const v of values) {
    const td = document.createElement("td");
    if (v instanceof Node) td.appendChild(v);
    else td.textContent = v === null || v === undefined ? "–" : String(v);
    tr.appendChild(td);
  }
  return tr;
}

function button(text, onClick) {
  const b = document.createElement("button");
  b.type = "button";
  b.textContent = text;
  b.addEventListener("click", onClick);
  return b;
}

/**
 * Mount the console in `root`. `api(path, {method, body, raw})` is the staff page's REST call
 * (it adds the staff token); `token()` the staff token (for the camera websocket). Errors are shown
 * in the console's own line, so a server without the study API leaves the rest of the page alone.
 */
export function mountStudyConsole(root, { api, token }) {
  root.innerHTML = TEMPLATE;
  const q = (sel) => root.querySelector(sel);
  const onError = (err) => {
    q("#study-error").textContent = err.message;
  };
  let studyId = null;
  let cameras = null;
  const guard = (fn) => (...args) => Promise.resolve(fn(...args)).catch(onError);

  async function loadLinks() {
    const { deadman_ms: deadmanMs, links } = await api("/api/operator-links");
    q("#link-quality tbody").replaceChildren(
      ...links.map((link) => {
        const r = linkRow(link, deadmanMs);
        const tr = cells([r.label, r.role, r.rtt, r.inputAge, r.frameDelay, r.lag, r.view, r.lateInputs, r.quality]);
        tr.dataset.quality = r.quality;
        return tr;
      }),
    );
  }

  async function loadStudies() {
    const studies = await api("/api/studies");
    q("#studies tbody").replaceChildren(
      ...studies.map((s) => {
        const tr = cells([s.id, s.name, s.task, s.status, s.n_participants]);
        tr.className = `clickable${s.id === studyId ? " selected" : ""}`;
        tr.addEventListener("click", guard(() => select(s.id)));
        return tr;
      }),
    );
  }

  async function select(id) {
    studyId = id;
    q("#study-detail").hidden = false;
    q("#study-title").textContent = String(id);
    q("#study-export").textContent = "";
    await Promise.all([loadStudies(), loadParticipants(), loadTrials(), loadLive()]);
  }

  async function loadParticipants() {
    const participants = await api(`/api/studies/${studyId}/participants`);
    q("#participants tbody").replaceChildren(
      ...participants.map((p) => {
        const exclude = button("Exclude…", guard(() => excludeParticipant(p)));
        const relink = button("New link", guard(() => newLink(p)));
        const tr = cells([p.pseudonym, p.latin_square_row, p.excluded ? `excluded: ${p.exclusion_reason}` : p.step, p.set_position, p.trial_index, p.excluded ? "" : wrap(relink, exclude)]);
        tr.dataset.pseudonym = p.pseudonym;
        tr.dataset.step = p.step;
        return tr;
      }),
    );
  }

  async function loadTrials() {
    const trials = await api(`/api/studies/${studyId}/trials`);
    const byId = new Map();
    q("#study-trials tbody").replaceChildren(
      ...trials.map((t) => {
        byId.set(t.id, t);
        const discard = t.status === "discarded" ? t.discard_reason : button("Discard…", guard(() => discardTrial(t)));
        const tr = cells([t.id, t.participant_id, t.set_position, t.trial_index, t.method, t.status, t.success, discard]);
        tr.dataset.status = t.status;
        return tr;
      }),
    );
  }

  async function loadLive() {
    if (studyId === null) return;
    const live = await api(`/api/studies/${studyId}/live`);
    q("#study-live").textContent = liveSummary(live);
    q("#study-live").dataset.participant = live.participant ? live.participant.pseudonym : "";
    q("#study-live").dataset.trial = live.trial ? String(live.trial.trial_index) : "";
    q("#study-live").dataset.set = live.set ? String(live.set.position) : "";
    if (live.group_names && live.alpha && live.alpha.length === live.group_names.length) {
      updateAlphaBars(q("#study-alpha"), live.group_names, live.alpha, live.intervening || live.alpha.map(() => false));
    }
    if (!cameras && token()) {
      const ws = location.protocol === "https:" ? "wss:" : "ws:";
      cameras = new CameraPanel(`${ws}//${location.host}/ws/cameras?token=${encodeURIComponent(token())}`, q("#study-cameras"));
      cameras.connect();
    }
  }

  function wrap(...nodes) {
    const span = document.createElement("span");
    span.append(...nodes);
    return span;
  }

  function showLink(text, link) {
    const out = q("#participant-link");
    const a = document.createElement("a");
    a.href = new URL(link, location.origin).href;
    a.textContent = a.href;
    a.target = "_blank";
    out.replaceChildren(`${text} (shown once): `, a);
    out.dataset.link = a.href;
  }

  async function addParticipant() {
    const pseudonym = q("#participant-pseudonym").value.trim();
    const created = await api(`/api/studies/${studyId}/participants`, { method: "POST", body: { pseudonym } });
    showLink(`Link for ${created.pseudonym}`, created.link);
    q("#participant-pseudonym").value = "";
    await loadParticipants();
  }

  async function newLink(p) {
    const created = await api(`/api/participants/${p.id}/link`, { method: "POST" });
    showLink(`New link for ${p.pseudonym} (the old one no longer works)`, created.link);
  }

  async function excludeParticipant(p) {
    const reason = (globalThis.prompt(`Exclude ${p.pseudonym}: why?`) || "").trim();
    if (!reason) return;
    await api(`/api/participants/${p.id}/exclude`, { method: "POST", body: { reason } });
    await loadParticipants();
  }

  async function discardTrial(t) {
    const reason = (globalThis.prompt(`Discard trial ${t.id}: why?`) || "").trim();
    if (!reason) return;
    await api(`/api/trials/${t.id}/discard`, { method: "POST", body: { reason } });
    await loadTrials();
  }

  async function setStatus(action) {
    await api(`/api/studies/${studyId}/${action}`, { method: "POST" });
    await Promise.all([loadStudies(), loadLive()]);
  }

  async function exportStudy() {
    const out = await api(`/api/studies/${studyId}/export`, { method: "POST" });
    const zip = await api(`/api/studies/${studyId}/export.zip`, { raw: true });
    const a = document.createElement("a");
    a.href = URL.createObjectURL(new Blob([zip], { type: "application/zip" }));
    a.download = `study-${studyId}.zip`;
    a.textContent = "download zip";
    q("#study-export").replaceChildren(`${out.directory} (${out.files.length} files) `, a);
    q("#study-export").dataset.directory = out.directory;
  }

  async function createStudy() {
    const form = q("#study-form");
    const get = (name) => form.elements[name];
    const body = studyBody({
      name: get("name").value,
      task: get("task").value,
      methods: get("methods").value,
      policies: get("policies").value,
      trialsPerSet: get("trialsPerSet").value,
      devicePractice: get("devicePractice").checked,
      teleopTrials: get("teleopTrials").value,
      practicePerMethod: get("practicePerMethod").value,
      tlx: get("tlx").checked,
      likert: [...form.querySelectorAll('input[name="likert"]:checked')].map((i) => i.value),
      blinded: get("blinded").checked,
      seed: get("seed").value,
      trialTimeoutS: get("trialTimeoutS").value,
      consentVersion: get("consentVersion").value,
      consentText: get("consentText").value,
    });
    const study = await api("/api/studies", { method: "POST", body });
    await select(study.id);
  }

  q("#btn-study-create").addEventListener("click", guard(createStudy));
  q("#btn-participant-add").addEventListener("click", guard(addParticipant));
  q("#btn-study-pause").addEventListener("click", guard(() => setStatus("pause")));
  q("#btn-study-resume").addEventListener("click", guard(() => setStatus("resume")));
  q("#btn-study-export").addEventListener("click", guard(exportStudy));

  async function tick() {
    if (!token()) return;
    await loadLinks();
    q("#study-error").textContent = "";
    if (studyId !== null) await Promise.all([loadLive(), loadParticipants(), loadTrials()]);
  }
  let ticking = false;
  setInterval(() => {
    if (ticking) return;
    ticking = true;
    tick().catch(onError).finally(() => (ticking = false));
  }, LIVE_PERIOD_MS);
  return { refresh: () => (token() ? loadStudies().catch(onError) : undefined), select: guard(select) };
}
