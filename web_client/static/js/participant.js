// The participant's page (`/study/<token>`): consent -> device check -> practice -> trial sets,
// with a questionnaire after each set (docs/user-study.md). The server keeps the step; this page
// always renders from GET /api/participant/state, so leaving and opening the link again resumes
// where the participant was. Method names never appear here: the server sends the set's label
// ("Method A, robot 1" when the study is blinded).

import { ParticipantApi, ParticipantApiError, linkToken } from "./participant_api.js";
import { DriveSession, InputSources } from "./participant_control.js";
import { QuestionnaireForm } from "./questionnaire.js";
import { SpaceMouseSource, XrControllerSource } from "./devices.js";

const POLL_MS = 1000; // state refresh while driving, paused or busy
const DEVICE_CHECK_MS = 100;
const STEPS = ["loading", "invalid", "busy", "paused", "excluded", "consent", "device", "drive", "questionnaire", "done"];
const DEVICE_NAMES = { spacemouse: "SpaceMouse", gamepad: "Gamepad", keyboard: "Keyboard", vr_controller: "VR controller" };

const $ = (id) => document.getElementById(id);
const api = new ParticipantApi(linkToken(location.pathname, location.search));
const sources = new InputSources();
const params = new URLSearchParams(location.search);
let drive = null; // the DriveSession, once practice begins (kept until done)
let state = null;
let questionnaireFor = null; // the set position whose questionnaire is on screen
let busy = false; // an API call of a button is in flight

function show(step) {
  if (!STEPS.includes(step)) throw new Error(`unknown step ${step}`);
  for (const name of STEPS) $(`step-${name}`).hidden = name !== step;
  document.body.dataset.step = step;
}

function setText(id, text) {
  const el = $(id);
  if (el.textContent !== text) el.textContent = text;
}

function pageError(err) {
  $("page-error").hidden = !err;
  $("page-error").textContent = err ? err.message : "";
}

async function refresh() {
  try {
    state = await api.state();
    pageError(null);
  } catch (err) {
    if (err instanceof ParticipantApiError && (err.status === 401 || err.status === 404)) {
      setText("invalid-text", `${err.message}. Ask the study staff for your personal link.`);
      show("invalid");
      return;
    }
    pageError(err);
    return;
  }
  await render();
}

async function render() {
  const s = state;
  setText("study-name", s.study ? `· ${s.study}` : "");
  setText("val-pseudonym", s.pseudonym || "–");
  setText("val-progress", `${s.sets_done ?? 0} / ${s.sets_total ?? 0} parts`);
  $("page-notice").hidden = !s.notice;
  setText("page-notice", s.notice || "");
  const drivingStep = s.step === "practice" || s.step === "trials";
  if (s.station && s.station.busy && drivingStep && !drive) {
    setText("busy-text", `${s.station.message || "Another participant is using the robot."} This page checks again by itself.`);
    return show("busy");
  }
  switch (s.step) {
    case "consent":
      return renderConsent(s);
    case "device_check":
      return renderDevice(s);
    case "practice":
    case "trials":
      return renderDrive(s);
    case "questionnaire":
      return renderQuestionnaire(s);
    case "paused":
      return show("paused");
    case "excluded":
      stopDrive();
      return show("excluded");
    case "done":
      stopDrive();
      return show("done");
    default:
      pageError(new Error(`the server sent an unknown step ${s.step}`));
  }
}

// ------------------------------------------------------------------------------- consent

function renderConsent(s) {
  setText("consent-text", s.consent.text);
  setText("consent-version", s.consent.version);
  for (const id of ["demo-robotics", "demo-arm"]) {
    const select = $(id);
    if (select.options.length === 0) {
      for (let v = 0; v <= 5; v++) select.add(new Option(String(v), String(v)));
    }
  }
  show("consent");
}

async function submitConsent() {
  const age = Number($("demo-age").value);
  const gender = $("demo-gender").value;
  const error = (text) => setText("consent-error", text);
  if (!Number.isInteger(age) || age < 18 || age > 120) return error("Please give your age (18 or older).");
  if (!gender) return error("Please choose a gender option (or 'prefer not to say').");
  if (!$("consent-agree").checked) return error("Please tick the box to agree, or close this page.");
  error("");
  await act(
    () =>
      api.consent(state.consent.version, {
        age,
        gender,
        robotics_experience: Number($("demo-robotics").value),
        arm_control_experience: Number($("demo-arm").value),
      }),
    error,
  );
}

// -------------------------------------------------------------------------------- device

let deviceTimer = null;
let chosenDevice = null;

function renderDevice(s) {
  const box = $("device-choices");
  if (box.childElementCount === 0) {
    for (const device of s.devices) {
      const label = document.createElement("label");
      label.innerHTML = `<input type="radio" name="device" value="${device}"> <span></span>`;
      label.querySelector("span").textContent = DEVICE_NAMES[device] || device;
      const input = label.querySelector("input");
      input.addEventListener("change", () => {
        chosenDevice = device;
        $("btn-device").disabled = false;
        input.blur(); // keys typed into a focused input are not the keyboard device's (devices.js)
      });
      box.appendChild(label);
    }
  }
  $("btn-spacemouse").disabled = !SpaceMouseSource.supported;
  $("btn-xr").hidden = !XrControllerSource.supported;
  deviceTimer ??= setInterval(() => {
    const active = sources.activity();
    const live = chosenDevice ? active[chosenDevice] : Object.values(active).some(Boolean);
    $("device-live").dataset.active = String(Boolean(live));
    setText("device-live", live ? "heard you: it works" : chosenDevice ? `waiting for the ${DEVICE_NAMES[chosenDevice]}…` : "waiting for input…");
  }, DEVICE_CHECK_MS);
  show("device");
}

// --------------------------------------------------------------------------------- drive

async function sceneUrl() {
  if (params.get("scene") === "off") return null;
  if (params.get("scene")) return params.get("scene");
  try {
    const response = await fetch("/api/scene-view", { headers: { Accept: "application/json" } });
    if (!response.ok) return null;
    const info = await response.json();
    if (info.port) return `${location.protocol}//${location.hostname}:${info.port}/`;
    return info.url || null;
  } catch {
    return null;
  }
}

async function startDrive() {
  let link;
  try {
    link = await api.session();
  } catch (err) {
    if (err instanceof ParticipantApiError && err.stationBusy) {
      setText("busy-text", `${err.message} This page checks again by itself.`);
      show("busy");
      return false;
    }
    throw err;
  }
  const ws = location.protocol === "https:" ? "wss:" : "ws:";
  const token = new URL(link.ws_url, location.href).searchParams.get("token") || link.token;
  drive = new DriveSession({
    wsUrl: `${ws}//${location.host}${link.ws_url}`,
    cameraUrl: `${ws}//${location.host}/ws/cameras?token=${encodeURIComponent(token)}`,
    sceneUrl: await sceneUrl(),
    sources,
    elements: {
      status: $("conn-status"),
      error: $("drive-error"),
      bars: $("alpha-bars"),
      holdBanner: $("hold-banner"),
      holdTitle: $("hold-title"),
      holdReason: $("hold-reason"),
      cameras: $("camera-views"),
      cameraCard: $("camera-card"),
      sceneFrame: $("scene-frame"),
      noticeAnchor: $("hold-banner"),
    },
  });
  drive.start();
  return true;
}

function stopDrive() {
  if (drive) drive.stop();
  drive = null;
}

async function renderDrive(s) {
  if (deviceTimer) clearInterval(deviceTimer);
  deviceTimer = null;
  if (!drive && !(await startDrive())) return;
  const set = s.set || {};
  const trial = s.trial;
  const counted = Number.isInteger(set.n_trials) && set.n_trials > 0;
  setText("set-label", set.label || "–");
  setText("val-kind", set.kind === "trial" ? "" : "(practice)");
  setText("val-trial", counted ? String(Math.min(set.n_trials, (set.trials_done ?? 0) + (trial ? 1 : 0)) || 1) : "–");
  setText("val-trials", counted ? String(set.n_trials) : "free");
  setText("trial-status", trial ? "Trial running: do the task, then press Done." : "Press Start trial when you are ready.");
  document.body.dataset.trial = trial ? "running" : "idle";
  $("btn-trial-start").disabled = busy || Boolean(trial);
  $("btn-trial-done").disabled = busy || !trial;
  $("btn-trial-giveup").disabled = busy || !trial;
  $("btn-practice-finish").hidden = set.kind !== "practice_device";
  show("drive");
}

// ------------------------------------------------------------------------- questionnaire

async function renderQuestionnaire(s) {
  const position = s.set ? s.set.position : null;
  if (questionnaireFor !== position || !$("questionnaire")) {
    const spec = await api.questionnaire();
    questionnaireFor = position;
    setText("q-set-label", s.set && s.set.label ? `(${s.set.label})` : "");
    new QuestionnaireForm($("questionnaire-box"), spec, async (answers) => {
      state = await api.answer(answers);
      questionnaireFor = null;
      window.scrollTo(0, 0);
      await render();
    });
  }
  show("questionnaire");
}

// ------------------------------------------------------------------------------- buttons

/** Run a button's API call once at a time; its error goes to `onError`, then the state is re-read. */
async function act(call, onError = (text) => setText("drive-error", text)) {
  if (busy) return;
  busy = true;
  try {
    const result = await call();
    onError("");
    if (result && result.step) state = result;
  } catch (err) {
    onError(err.message);
  } finally {
    busy = false;
  }
  await refresh();
}

function wire() {
  $("btn-consent").addEventListener("click", submitConsent);
  $("btn-device").addEventListener("click", () => act(() => api.device(chosenDevice), (t) => setText("device-error", t)));
  $("btn-spacemouse").addEventListener("click", () => sources.spaceMouse.request().catch((err) => setText("device-error", err.message)));
  $("btn-xr").addEventListener("click", () => (sources.xr.session ? sources.xr.stop() : sources.xr.start()).catch((err) => setText("device-error", err.message)));
  $("btn-trial-start").addEventListener("click", () => act(() => api.startTrial()));
  $("btn-trial-done").addEventListener("click", () => act(() => api.stopTrial(state.trial.id, "done")));
  $("btn-trial-giveup").addEventListener("click", () => act(() => api.stopTrial(state.trial.id, "gave_up")));
  $("btn-practice-finish").addEventListener("click", () => act(() => api.finishPractice()));
  // Buttons must not keep keyboard focus, or Space (the gripper) would press them again.
  document.querySelectorAll("button").forEach((b) => b.addEventListener("click", () => b.blur()));
}

wire();
refresh();
setInterval(() => {
  const step = document.body.dataset.step;
  if (!busy && ["drive", "busy", "paused", "loading"].includes(step)) refresh();
}, POLL_MS);

// For tests and debugging from the console.
globalThis.blendaggerStudy = {
  get state() { return state; },
  get drive() { return drive; },
  refresh,
};
