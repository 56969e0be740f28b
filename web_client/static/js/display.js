// Live display: alpha bars and the alpha-over-time chart with intervention spans.

export const GROUP_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b"];

/** Alpha samples over a sliding time window (seconds on the station's clock). */
export class AlphaHistory {
  constructor(windowS = 30) {
    this.windowS = windowS;
    this.samples = []; // {t, alpha: number[], intervening: bool}
  }

  push(timeS, alpha, intervening) {
    const last = this.samples[this.samples.length - 1];
    if (last && timeS < last.t) this.samples = []; // the station restarted its clock
    this.samples.push({ t: timeS, alpha: [...alpha], intervening: intervening.some(Boolean) });
    const cutoff = timeS - this.windowS;
    let drop = 0;
    while (drop < this.samples.length && this.samples[drop].t < cutoff) drop++;
    if (drop) this.samples.splice(0, drop);
  }

  /** [startS, endS] spans where the operator intervened in any group. */
  interventionSpans() {
    const spans = [];
    let start = null;
    for (const s of this.samples) {
      if (s.intervening && start === null) start = s.t;
      if (!s.intervening && start !== null) {
        spans.push([start, s.t]);
        start = null;
      }
    }
    if (start !== null) spans.push([start, this.samples[this.samples.length - 1].t]);
    return spans;
  }
}

/** A round axis step (1, 2 or 5 times a power of ten) giving about `ticks` intervals. */
export function niceStep(span, ticks = 4) {
  const raw = span / ticks;
  const power = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * power).find((s) => s >= raw);
  return step ?? 10 * power;
}

/**
 * Draw alpha(t) for every group over the window, intervention spans shaded. Time labels count
 * back from now (live view) or, with `fromStart`, forward from the first sample (episodes).
 */
export function drawAlphaChart(canvas, history, groupNames, { fromStart = false } = {}) {
  const ctx = canvas.getContext("2d");
  const dpr = globalThis.devicePixelRatio || 1;
  const w = canvas.clientWidth || canvas.width;
  const h = canvas.clientHeight || canvas.height;
  if (canvas.width !== Math.round(w * dpr)) canvas.width = Math.round(w * dpr);
  if (canvas.height !== Math.round(h * dpr)) canvas.height = Math.round(h * dpr);
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, h);
  const padL = 34, padB = 18, padT = 6, padR = 8;
  const pw = w - padL - padR, ph = h - padT - padB;
  const samples = history.samples;
  const tEnd = samples.length ? samples[samples.length - 1].t : 0;
  const tStart = tEnd - history.windowS;
  const x = (t) => padL + ((t - tStart) / history.windowS) * pw;
  const y = (a) => padT + (1 - a) * ph;

  ctx.fillStyle = "rgba(214, 39, 40, 0.18)";
  for (const [a, b] of history.interventionSpans()) ctx.fillRect(x(a), padT, Math.max(1, x(b) - x(a)), ph);

  ctx.strokeStyle = "#bbb";
  ctx.lineWidth = 1;
  ctx.fillStyle = "#555";
  ctx.font = "11px sans-serif";
  for (const a of [0, 0.5, 1]) {
    ctx.beginPath();
    ctx.moveTo(padL, y(a));
    ctx.lineTo(padL + pw, y(a));
    ctx.stroke();
    ctx.fillText(a.toFixed(1), 4, y(a) + 4);
  }
  const step = niceStep(history.windowS);
  const digits = step < 1 ? 1 : 0;
  for (let k = 0; k * step <= history.windowS + 1e-9; k++) {
    const t = fromStart ? tStart + k * step : tEnd - k * step;
    const label = fromStart ? `${(k * step).toFixed(digits)}s` : `-${(k * step).toFixed(digits)}s`;
    ctx.fillText(label, Math.min(x(t) - 10, w - 30), h - 4);
  }

  groupNames.forEach((_, g) => {
    ctx.strokeStyle = GROUP_COLOURS[g % GROUP_COLOURS.length];
    ctx.lineWidth = 2;
    ctx.beginPath();
    samples.forEach((s, i) => (i ? ctx.lineTo(x(s.t), y(s.alpha[g])) : ctx.moveTo(x(s.t), y(s.alpha[g]))));
    ctx.stroke();
  });
}

/** Keep one bar per group in `container`, width = alpha. */
export function updateAlphaBars(container, groupNames, alpha, intervening) {
  if (container.dataset.groups !== groupNames.join(",")) {
    container.replaceChildren();
    groupNames.forEach((name, g) => {
      const row = document.createElement("div");
      row.className = "bar-row";
      row.innerHTML = `<span class="bar-label"></span><div class="bar-track"><div class="bar-fill"></div></div><span class="bar-value"></span>`;
      row.querySelector(".bar-label").textContent = name;
      row.querySelector(".bar-fill").style.background = GROUP_COLOURS[g % GROUP_COLOURS.length];
      row.dataset.group = name;
      container.appendChild(row);
    });
    container.dataset.groups = groupNames.join(",");
  }
  container.querySelectorAll(".bar-row").forEach((row, g) => {
    const a = alpha[g];
    row.querySelector(".bar-fill").style.width = `${Math.round(a * 100)}%`;
    row.querySelector(".bar-value").textContent = a.toFixed(2);
    row.dataset.alpha = a.toFixed(4);
    row.classList.toggle("intervening", Boolean(intervening[g]));
  });
}

/** The standing caveat about the policy (e.g. its confidence is fixed at C = 1, so alpha
 * follows the operator's input alone), or null. Shown beside, not instead of, a hold banner. */
export function policyWarning(s) {
  const text = typeof s.policy_warning === "string" ? s.policy_warning.trim() : "";
  return text ? text : null;
}

/** The banner for a snapshot: null when the robot moves normally (and recording works). */
export function holdBanner(s) {
  const reason = s.hold_reason || "";
  if (s.episode_state === "estopped" || /emergency/i.test(reason)) {
    return { kind: "estop", title: "EMERGENCY STOP", text: reason || "the robot is stopped" };
  }
  if (s.recorder_error) {
    return { kind: "recorder", title: "RECORDING FAILED — DATA IS NOT BEING SAVED", text: s.recorder_error };
  }
  if (s.camera_error) {
    const running = s.episode_state === "running";
    return { kind: "camera", title: running ? "CAMERA STALE — ROBOT HOLDING" : "CAMERA STALE", text: s.camera_error };
  }
  if (s.deadman_tripped || /^deadman/i.test(reason)) {
    return { kind: "deadman", title: "DEADMAN", text: reason || "operator input stopped arriving; the policy has control" };
  }
  if (!s.holding) return null;
  if (s.episode_state !== "running") return { kind: "idle", title: "Robot idle", text: reason || "no episode running" };
  const lost = /worker|policy/i.test(reason);
  return { kind: lost ? "worker" : "hold", title: lost ? "POLICY WORKER LOST — ROBOT HOLDING" : "ROBOT HOLDING", text: reason };
}
