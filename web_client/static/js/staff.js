// The staff page: operator links, jobs, experiments, rounds, episodes, against the lab REST API.

import { AlphaHistory, drawAlphaChart, GROUP_COLOURS } from "./display.js";
import { parseEpisode, row } from "./episode.js";
import { absoluteLink, expiresText, successSeries } from "./staff_data.js";
import { mountStudyConsole } from "./study_console.js";

const TOKEN_KEY = "blendagger.staffToken";
const $ = (id) => document.getElementById(id);
let token = localStorage.getItem(TOKEN_KEY) || "";
let selectedExperiment = null;

class ApiError extends Error {}

async function api(path, { method = "GET", body, raw = false } = {}) {
  const headers = { Authorization: `Bearer ${token}` };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const response = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  if (!response.ok) {
    let detail = response.statusText;
    try {
      const json = await response.json();
      detail = typeof json.detail === "string" ? json.detail : JSON.stringify(json.detail ?? json);
    } catch {}
    throw new ApiError(`${method} ${path}: ${response.status} ${detail}`);
  }
  return raw ? response.arrayBuffer() : response.json();
}

function reportError(err) {
  $("api-error").hidden = false;
  $("api-error").textContent = err.message;
  $("api-status").dataset.state = "error";
  $("api-status").textContent = "error";
}

function ok() {
  $("api-error").hidden = true;
  $("api-status").dataset.state = "ok";
  $("api-status").textContent = "connected";
}

function cells(tr, values) {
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
  b.textContent = text;
  b.addEventListener("click", onClick);
  return b;
}

// ------------------------------------------------------------------------- sessions

async function loadSessions() {
  const sessions = await api("/api/sessions");
  const body = $("sessions").querySelector("tbody");
  body.replaceChildren(
    ...sessions.reverse().map((s) =>
      cells(document.createElement("tr"), [
        s.label || s.id,
        s.station,
        expiresText(s.expires_at, Date.now()),
        s.active ? "active" : s.revoked_at ? "revoked" : "expired",
        s.active ? button("Revoke", () => revokeSession(s.id)) : "",
      ]),
    ),
  );
}

async function createSession() {
  const label = $("session-label").value.trim();
  const ttl_s = Number($("session-ttl").value) * 60;
  const created = await api("/api/sessions", { method: "POST", body: { label, ttl_s } });
  const url = absoluteLink(created.link, location.origin);
  const out = $("session-created");
  out.replaceChildren();
  const a = document.createElement("a");
  a.href = url;
  a.textContent = url;
  a.target = "_blank";
  out.append("New link (shown once): ", a);
  out.dataset.link = url;
  await loadSessions();
}

async function revokeSession(id) {
  await api(`/api/sessions/${encodeURIComponent(id)}`, { method: "DELETE" });
  await loadSessions();
}

// ----------------------------------------------------------------------------- jobs

async function loadJobs() {
  const jobs = await api("/api/jobs");
  const body = $("jobs").querySelector("tbody");
  body.replaceChildren(
    ...jobs.slice(0, 20).map((j) => {
      const bar = document.createElement("span");
      bar.className = "progress";
      bar.innerHTML = "<div></div>";
      bar.firstChild.style.width = `${Math.round(100 * j.progress)}%`;
      const wrap = document.createElement("span");
      wrap.append(bar, ` ${Math.round(100 * j.progress)} %`);
      return cells(document.createElement("tr"), [j.id, j.kind, j.status, wrap, j.message]);
    }),
  );
}

// ---------------------------------------------------------------------- experiments

async function loadExperiments() {
  const experiments = await api("/api/experiments");
  const body = $("experiments").querySelector("tbody");
  body.replaceChildren(
    ...experiments.map((e) => {
      const tr = cells(document.createElement("tr"), [e.id, e.name, e.task, e.lineages.map((l) => l.mode).join(", ")]);
      tr.className = "clickable";
      tr.dataset.id = e.id;
      tr.addEventListener("click", () => selectExperiment(e).catch(reportError));
      return tr;
    }),
  );
  if (!selectedExperiment && experiments.length) await selectExperiment(experiments[0]);
}

async function selectExperiment(experiment) {
  selectedExperiment = experiment;
  $("experiments").querySelectorAll("tr").forEach((tr) => tr.classList.toggle("selected", tr.dataset.id === String(experiment.id)));
  $("exp-title").textContent = `— ${experiment.name}`;
  const roundsByLineage = {};
  for (const lineage of experiment.lineages) {
    roundsByLineage[lineage.id] = await api(`/api/lineages/${lineage.id}/rounds`);
  }
  const series = successSeries(experiment.lineages, roundsByLineage);
  drawSuccessChart($("success-chart"), series);
  $("success-legend").replaceChildren(
    ...series.map((s, i) => {
      const span = document.createElement("span");
      span.style.color = GROUP_COLOURS[i % GROUP_COLOURS.length];
      span.textContent = `■ ${s.label}  `;
      return span;
    }),
  );
  const list = $("rounds");
  list.replaceChildren();
  for (const lineage of experiment.lineages) {
    for (const r of roundsByLineage[lineage.id]) {
      const b = button(`${lineage.mode} round ${r.index} (${r.status})`, () => loadEpisodes(r, lineage).catch(reportError));
      b.dataset.roundId = r.id;
      list.appendChild(b);
    }
  }
}

function drawSuccessChart(canvas, series) {
  const ctx = canvas.getContext("2d");
  const w = (canvas.width = canvas.clientWidth || canvas.width);
  const h = (canvas.height = canvas.clientHeight || canvas.height);
  ctx.clearRect(0, 0, w, h);
  const pad = { l: 36, r: 10, t: 8, b: 22 };
  const maxRound = Math.max(1, ...series.flatMap((s) => s.points.map((p) => p[0])));
  const x = (r) => pad.l + (r / maxRound) * (w - pad.l - pad.r);
  const y = (v) => pad.t + (1 - v) * (h - pad.t - pad.b);
  ctx.font = "11px sans-serif";
  ctx.fillStyle = "#555";
  ctx.strokeStyle = "#ddd";
  for (const v of [0, 0.25, 0.5, 0.75, 1]) {
    ctx.beginPath();
    ctx.moveTo(pad.l, y(v));
    ctx.lineTo(w - pad.r, y(v));
    ctx.stroke();
    ctx.fillText(`${Math.round(v * 100)}%`, 2, y(v) + 4);
  }
  for (let r = 0; r <= maxRound; r++) ctx.fillText(`R${r}`, x(r) - 6, h - 6);
  series.forEach((s, i) => {
    ctx.strokeStyle = ctx.fillStyle = GROUP_COLOURS[i % GROUP_COLOURS.length];
    ctx.lineWidth = 2;
    ctx.beginPath();
    s.points.forEach(([r, v], k) => (k ? ctx.lineTo(x(r), y(v)) : ctx.moveTo(x(r), y(v))));
    ctx.stroke();
    for (const [r, v] of s.points) ctx.fillRect(x(r) - 3, y(v) - 3, 6, 6);
  });
}

// ------------------------------------------------------------------------- episodes

async function loadEpisodes(round, lineage) {
  const episodes = await api(`/api/episodes?round_id=${round.id}`);
  showEpisodes(episodes, `— ${lineage.mode} round ${round.index}`);
}

async function loadRecentEpisodes() {
  const episodes = await api("/api/episodes?limit=1000");
  showEpisodes(episodes.slice(-50).reverse(), "— most recent");
}

function showEpisodes(episodes, title) {
  $("episodes-title").textContent = title;
  const body = $("episodes").querySelector("tbody");
  body.replaceChildren(
    ...episodes.map((e) =>
      cells(document.createElement("tr"), [
        e.id, e.source, e.mode, e.n_ticks, e.status, e.success === null ? "–" : e.success ? "yes" : "no",
        e.has_file ? button("α plot", () => plotEpisode(e.id).catch(reportError)) : "",
      ]),
    ),
  );
  body.querySelectorAll("tr").forEach((tr, i) => (tr.dataset.episode = episodes[i].id));
}

async function plotEpisode(id) {
  const episode = parseEpisode(await api(`/api/episodes/${encodeURIComponent(id)}/file`, { raw: true }));
  const t = episode.columns.t_monotonic_s;
  const duration = episode.nTicks > 1 ? t.data[episode.nTicks - 1] - t.data[0] : 1;
  const history = new AlphaHistory(Math.max(duration, 1e-3));
  for (let k = 0; k < episode.nTicks; k++) {
    history.push(t.data[k] - t.data[0], row(episode.columns.alpha, k), row(episode.columns.intervening, k));
  }
  drawAlphaChart($("episode-chart"), history, episode.header.group_names, { fromStart: true });
  $("episode-title").textContent = `α over episode ${id} (${episode.nTicks} ticks, ${duration.toFixed(1)} s)`;
  $("episode-legend").textContent = `${episode.header.group_names.join(" / ")}; red: intervention`;
  $("episode-chart").dataset.episode = id;
}

// ---------------------------------------------------------------------------- start

async function refresh() {
  if (!token) {
    $("api-status").textContent = "enter the staff token";
    return;
  }
  try {
    await Promise.all([loadSessions(), loadJobs(), loadExperiments(), loadRecentEpisodes()]);
    ok();
  } catch (err) {
    reportError(err);
  }
}

$("staff-token").value = token;
$("btn-token").addEventListener("click", () => {
  token = $("staff-token").value.trim();
  localStorage.setItem(TOKEN_KEY, token);
  selectedExperiment = null;
  refresh();
});
$("btn-session").addEventListener("click", () => createSession().catch(reportError));
$("btn-recent").addEventListener("click", () => loadRecentEpisodes().catch(reportError));
const studies = mountStudyConsole($("study-console"), { api, token: () => token });
$("btn-token").addEventListener("click", () => studies.refresh());
refresh();
studies.refresh();
setInterval(() => token && loadJobs().catch(reportError), 2000);
