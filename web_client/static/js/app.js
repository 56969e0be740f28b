// The operator page: wires devices, the websocket, the live display, the cameras and the 3D view.

import { AlphaHistory, drawAlphaChart, holdBanner, policyWarning, updateAlphaBars } from "./display.js";
import { CameraPanel } from "./cameras.js";
import { GamepadSource, KeyboardSource, SpaceMouseSource, XrControllerSource } from "./devices.js";
import { AXES, combineTwists, normaliseSettings, shapeTwist } from "./input.js";
import { OperatorLink } from "./connection.js";
import { mountLoadMonitor } from "./load_monitor.js";

const SETTINGS_KEY = "blendagger.inputSettings.v1";
const INPUT_RATE_HZ = 60;
const PING_PERIOD_MS = 1000;
const CAMERA_BADGE_PERIOD_MS = 100; // camera ages and STALE counters tick on the page at 10 Hz
const CLAIM_GRACE_MS = 1500;

const $ = (id) => document.getElementById(id);

function loadSettings() {
  try {
    return normaliseSettings(JSON.parse(localStorage.getItem(SETTINGS_KEY) || "{}"));
  } catch {
    return normaliseSettings({});
  }
}

function saveSettings(settings) {
  localStorage.setItem(SETTINGS_KEY, JSON.stringify(settings));
}

const params = new URLSearchParams(location.search);
const token = params.get("token") || "";
let settings = loadSettings();
let lastState = null;
let claimSentAtMs = -Infinity;
let renderQueued = false;
let lastCommand = { twist: [0, 0, 0, 0, 0, 0], gripper: 0, gripperActive: false };
const history = new AlphaHistory(30);

const wsScheme = location.protocol === "https:" ? "wss:" : "ws:";
const wsUrl = `${wsScheme}//${location.host}/ws/operator${token ? `?token=${encodeURIComponent(token)}` : ""}`;

const link = new OperatorLink(wsUrl, {
  onState: (state) => {
    lastState = state;
    history.push(state.time_s, state.alpha, state.intervening);
    if (!renderQueued) {
      renderQueued = true;
      requestAnimationFrame(render);
    }
  },
  onError: (error) => showError(error),
  onStatus: ({ state, detail }) => showConnection(state, detail),
  onAck: (ack) => setText("last-ack", ack.detail),
});

const spaceMouse = new SpaceMouseSource(() => settings.spacemouseFullScale);
const gamepad = new GamepadSource();
const keyboard = new KeyboardSource(globalThis, () => sendZeroNow());
const xr = new XrControllerSource(() => settings, () => renderDevices());
let xrError = ""; // why the last VR start failed, shown until the next start

function controlling() {
  return Boolean(lastState && lastState.you_control) || performance.now() - claimSentAtMs < CLAIM_GRACE_MS;
}

/** The page's devices count while it has focus; a VR controller while its XR session is shown. */
function currentCommand(pageFocused) {
  const sources = pageFocused ? [spaceMouse.command(), gamepad.command(), keyboard.command(settings.keyboardLevel)] : [];
  if (xr.visible) sources.push(xr.command());
  const twist = shapeTwist(combineTwists(sources.map((s) => s.twist)), settings);
  const gripperSource = sources.find((s) => s.gripperActive);
  return {
    twist,
    gripper: gripperSource ? gripperSource.gripper : 0,
    gripperActive: Boolean(gripperSource),
  };
}

function focused() {
  return document.visibilityState === "visible" && document.hasFocus();
}

function tick() {
  const cmd = currentCommand(focused());
  lastCommand = cmd;
  if (link.open && controlling()) link.sendInput(cmd);
  renderDevices();
}

function sendZeroNow() {
  spaceMouse.clear();
  lastCommand = { twist: [0, 0, 0, 0, 0, 0], gripper: 0, gripperActive: false };
  if (link.open && controlling()) link.sendInput(lastCommand);
}

// ------------------------------------------------------------------------------- display

function setText(id, text) {
  const el = $(id);
  if (el && el.textContent !== text) el.textContent = text;
}

const fmt = (xs) => xs.map((v) => v.toFixed(2)).join(" / ");

function render() {
  renderQueued = false;
  const s = lastState;
  if (!s) return;
  updateAlphaBars($("alpha-bars"), s.group_names, s.alpha, s.intervening);
  drawAlphaChart($("alpha-chart"), history, s.group_names);
  setText("groups-legend", s.group_names.join(" / "));
  setText("val-similarity", fmt(s.similarity));
  setText("val-magnitude", fmt(s.magnitude));
  setText("val-confidence", s.confidence.toFixed(2));
  setText("val-mode", s.mode);
  setText("val-episode", s.episode_state);
  setText("val-tick", String(s.tick));
  setText("val-controller", s.you_control ? "you" : s.controller || "nobody");
  document.body.dataset.youControl = String(Boolean(s.you_control));
  document.body.dataset.episode = s.episode_state;
  $("btn-claim").disabled = Boolean(s.you_control);
  $("btn-release").disabled = !s.you_control;
  // Only the controller starts and stops episodes (the server refuses anyone else, and a start
  // while one runs); the buttons say so instead of answering with an error.
  $("btn-start").disabled = !s.you_control || s.episode_state !== "idle";
  $("btn-stop").disabled = !s.you_control || s.episode_state !== "running";
  const hold = holdBanner(s);
  const banner = $("hold-banner");
  banner.hidden = hold === null;
  if (hold !== null) {
    banner.dataset.kind = hold.kind;
    setText("hold-title", hold.title);
    setText("hold-reason", hold.text);
  }
  const caveat = policyWarning(s);
  $("policy-warning").hidden = caveat === null;
  setText("policy-warning-text", caveat ?? "");
  setText("val-episode-id", s.episode_id ? `${s.episode_id} · tick ${s.episode_tick}` : "–");
  const rtt = link.quality.medianRttMs;
  setText("val-rtt", rtt === null ? "–" : `${rtt.toFixed(0)} ms`);
  const echo = link.quality.medianInputEchoMs;
  setText("val-echo", echo === null ? "–" : `${echo.toFixed(0)} ms`);
  setText("val-dropped", `${link.quality.droppedTicks} (${(100 * link.quality.dropFraction).toFixed(1)} %)`);
  const server = s.latencies_ms || {};
  setText("val-latency", Object.entries(server).map(([k, v]) => `${k} ${Number(v).toFixed(1)}`).join(", ") || "–");
}

function renderDevices() {
  setText("dev-keyboard", keyboard.state.active ? `keys: ${[...keyboard.state.held].join(" ")}` : "idle");
  setText("dev-gamepad", gamepad.name ? gamepad.name : "none (press a button on the pad)");
  setText(
    "dev-spacemouse",
    !SpaceMouseSource.supported ? "WebHID not available (use Chrome or Edge)" : spaceMouse.name || "not connected",
  );
  setText("dev-command", lastCommand.twist.map((v, i) => `${AXES[i]} ${v.toFixed(2)}`).join("  "));
  setText("dev-gripper", lastCommand.gripperActive ? (lastCommand.gripper > 0 ? "closing" : "opening") : "–");
  const xrIdle = xrError ? `could not start: ${xrError}` : "not started";
  setText("dev-xr", XrControllerSource.supported ? xr.name || xrIdle : "WebXR not available (needs HTTPS or localhost)");
  setText("btn-xr", xr.session ? "Stop VR" : "Start VR controller…");
  setText("val-sent", String(link.framesSent));
}

function showConnection(state, detail) {
  const el = $("conn-status");
  el.dataset.state = state;
  const text = {
    connecting: "connecting…",
    open: "connected",
    closed: `disconnected (${detail}), retrying`,
    refused: `refused: ${detail}`,
  }[state];
  el.textContent = text || state;
  $("refused-banner").hidden = state !== "refused";
}

function showError(error) {
  const el = $("last-error");
  el.textContent = `${error.code}: ${error.message}`;
  el.dataset.code = error.code;
  if (error.code === "unauthorized") $("refused-banner").hidden = false;
}

// ------------------------------------------------------------------------------ settings

function buildSettingsForm() {
  const form = $("settings");
  const row = (label, key, index, min, max, step) => {
    const id = index === null ? `set-${key}` : `set-${key}-${index}`;
    const value = index === null ? settings[key] : settings[key][index];
    const wrap = document.createElement("label");
    wrap.innerHTML = `<span></span><input type="number" id="${id}" min="${min}" max="${max}" step="${step}">`;
    wrap.querySelector("span").textContent = label;
    const input = wrap.querySelector("input");
    input.value = String(value);
    input.addEventListener("change", () => {
      const next = structuredClone(settings);
      const v = Number(input.value);
      if (index === null) next[key] = v;
      else next[key][index] = v;
      settings = normaliseSettings(next);
      saveSettings(settings);
      input.value = String(index === null ? settings[key] : settings[key][index]);
    });
    form.appendChild(wrap);
  };
  row("deadzone", "deadzone", null, 0, 0.9, 0.01);
  row("key deflection", "keyboardLevel", null, 0, 1, 0.05);
  row("SpaceMouse full scale", "spacemouseFullScale", null, 1, 32767, 10);
  row("VR full scale (m)", "xrFullScaleM", null, 0.01, 1, 0.01);
  row("VR full scale (rad)", "xrFullScaleRad", null, 0.05, 3.14, 0.05);
  AXES.forEach((axis, i) => row(`sensitivity ${axis}`, "sensitivity", i, 0, 4, 0.1));
}

// ------------------------------------------------------------------------------- 3D view

const DEFAULT_SCENE_PORT = 8081; // server.station.settings.ServerSettings.scene_view_port
let sceneNote = ""; // what the station's 3D view does not draw (e.g. no arm model offline)

/**
 * Where the viser 3D view is served, in order: the page's `?scene=` parameter (`off`: none), a
 * `<meta name="blendagger-scene-url">`, the server's `GET /api/scene-view` ({url, port}), and
 * finally the default port on this host if something answers there.
 */
async function sceneUrl() {
  if (params.get("scene") === "off") return null; // e.g. a weak machine without WebGL
  if (params.get("scene")) return params.get("scene");
  const meta = document.querySelector('meta[name="blendagger-scene-url"]');
  if (meta && meta.content) return meta.content;
  const onThisHost = (port) => `${location.protocol}//${location.hostname}:${port}/`;
  try {
    const response = await fetch("/api/scene-view", { headers: { Accept: "application/json" } });
    if (response.ok) {
      const info = await response.json();
      sceneNote = typeof info.note === "string" ? info.note.replace(/\*\*/g, "") : "";
      if (info.port) return onThisHost(info.port);
      if (info.url) return info.url;
      return null;
    }
  } catch {}
  try {
    await fetch(onThisHost(DEFAULT_SCENE_PORT), { mode: "no-cors", cache: "no-store" });
    return onThisHost(DEFAULT_SCENE_PORT);
  } catch {
    return null;
  }
}

async function mountScene() {
  const url = await sceneUrl();
  const frame = $("scene-frame");
  if (!url) {
    setText("scene-status", "3D view not available on this station (or turned off with ?scene=off)");
    return;
  }
  frame.src = url;
  frame.hidden = false;
  setText("scene-status", sceneNote);
}

// ------------------------------------------------------------------------------- cameras

function mountCameras() {
  const url = `${wsScheme}//${location.host}/ws/cameras${token ? `?token=${encodeURIComponent(token)}` : ""}`;
  const panel = new CameraPanel(url, $("camera-views"), {
    onHello: (names) => {
      $("camera-card").hidden = names.length === 0;
    },
  });
  panel.connect();
  setInterval(() => panel.render(), CAMERA_BADGE_PERIOD_MS);
  return panel;
}

// --------------------------------------------------------------------------------- start

function wireButtons() {
  $("btn-claim").addEventListener("click", () => {
    claimSentAtMs = performance.now();
    link.sendCommand("claim");
  });
  $("btn-release").addEventListener("click", () => {
    sendZeroNow();
    link.sendCommand("release");
    claimSentAtMs = -Infinity;
  });
  $("btn-start").addEventListener("click", () => link.sendCommand("start_episode"));
  $("btn-stop").addEventListener("click", () => link.sendCommand("stop_episode"));
  $("btn-spacemouse").addEventListener("click", async () => {
    try {
      await spaceMouse.request();
    } catch (err) {
      setText("dev-spacemouse", `could not open: ${err.message}`);
    }
  });
  $("btn-spacemouse").disabled = !SpaceMouseSource.supported;
  $("xr-row").hidden = !XrControllerSource.supported; // the picker lists VR where the browser has WebXR
  $("btn-xr").hidden = !XrControllerSource.supported;
  $("btn-xr").addEventListener("click", async () => {
    xrError = "";
    try {
      if (xr.session) await xr.stop();
      else await xr.start();
    } catch (err) {
      xrError = err.message;
    }
    renderDevices();
  });
  // Buttons must not keep keyboard focus, or Space (gripper) would click them again.
  document.querySelectorAll("button").forEach((b) => b.addEventListener("click", () => b.blur()));
}

if (!token) $("token-missing").hidden = false;
buildSettingsForm();
wireButtons();
spaceMouse.restore().catch(() => {});
link.connect();
setInterval(tick, 1000 / INPUT_RATE_HZ);
setInterval(() => link.sendCommand("ping"), PING_PERIOD_MS);
mountScene();
const cameras = token ? mountCameras() : null;
// Input keeps its own 60 Hz timer above; the monitor sheds 3D-view and camera work when this
// computer falls behind, and reports the link so the station can judge input by our clock.
const load = mountLoadMonitor({
  sceneFrame: $("scene-frame"),
  cameras,
  link,
  anchor: $("hold-banner"),
  keepFull: params.get("degrade") === "off",
});

// For tests and debugging from the console.
globalThis.blendagger = {
  link,
  history,
  cameras,
  load,
  xr,
  get state() { return lastState; },
  get command() { return lastCommand; },
  get keyboardEventMs() { return keyboard.lastDownMs; },
};
