// A slow computer must not make control late (issue 15, item 7). The page measures its own
// animation-frame delay and timer (event-loop) lag, and when they grow it sheds the work it can
// do without: first the 3D view's resolution and the camera frame rate, then both are paused,
// with a notice. Input sampling stays on its own timer (app.js), never behind rendering; the
// station drops input that arrives older than its deadman by this page's clock (link reports,
// server/station/link_quality.py), so what lateness remains holds the robot instead of steering it.
//
// LoadMonitor and DegradationLadder are pure (time passed in) and run in node's tests;
// mountLoadMonitor is the DOM glue.

/** The ladder's steps, lightest first. sceneScale: the 3D view's share of its box in each
 *  dimension (drawn smaller, shown scaled up: a quarter of the pixels at 0.5); cameraIntervalMs:
 *  the least time between shown frames of one camera (Infinity: paused). */
export const LEVELS = Object.freeze([
  Object.freeze({ name: "full", sceneScale: 1, scenePaused: false, cameraIntervalMs: 0 }),
  Object.freeze({ name: "reduced", sceneScale: 0.5, scenePaused: false, cameraIntervalMs: 200 }),
  Object.freeze({ name: "low", sceneScale: 0.35, scenePaused: false, cameraIntervalMs: 1000 }),
  Object.freeze({ name: "paused", sceneScale: 1, scenePaused: true, cameraIntervalMs: Infinity }),
]);

export const LADDER_DEFAULTS = Object.freeze({
  degradeAboveMs: 50, // load (ms beyond the period, 90th percentile) that is too much
  restoreBelowMs: 12, // ... that is little enough to try one step back up
  degradeAfterMs: 1000, // overloaded this long: one step down
  restoreAfterMs: 10000, // calm this long: one step up
  maxRestoreAfterMs: 300000, // the wait to step up doubles each time a step up overloaded again
});

function percentile(values, q) {
  if (values.length === 0) return 0;
  const sorted = [...values].sort((a, b) => a - b);
  return sorted[Math.min(sorted.length - 1, Math.floor(q * sorted.length))];
}

/**
 * Frame delay: how much later than `framePeriodMs` each animation frame came. Event-loop lag:
 * how much later than scheduled a periodic timer fired. Both over the last `windowMs`.
 */
export class LoadMonitor {
  constructor({ windowMs = 2000, framePeriodMs = 1000 / 60 } = {}) {
    this.windowMs = windowMs;
    this.framePeriodMs = framePeriodMs;
    this.frames = []; // [atMs, delayMs]
    this.lags = []; // [atMs, lagMs]
    this.lastFrameMs = null;
  }

  /** An animation frame ran at `nowMs`. */
  frame(nowMs) {
    if (this.lastFrameMs !== null) this.add(this.frames, nowMs, nowMs - this.lastFrameMs - this.framePeriodMs);
    this.lastFrameMs = nowMs;
  }

  /** A timer due at `dueMs` ran at `nowMs`. */
  timer(dueMs, nowMs) {
    this.add(this.lags, nowMs, nowMs - dueMs);
  }

  /** Frames stop while the page is hidden: forget the gap instead of calling it a delay. */
  resetFrames() {
    this.lastFrameMs = null;
  }

  add(list, nowMs, valueMs) {
    list.push([nowMs, Math.max(0, valueMs)]);
    while (list.length && list[0][0] < nowMs - this.windowMs) list.shift();
  }

  prune(nowMs) {
    for (const list of [this.frames, this.lags]) while (list.length && list[0][0] < nowMs - this.windowMs) list.shift();
  }

  /** 90th percentiles over the window (ms); a frame loop that stopped entirely counts as its gap. */
  stats(nowMs) {
    this.prune(nowMs);
    let frameDelayMs = percentile(this.frames.map(([, v]) => v), 0.9);
    if (this.lastFrameMs !== null) frameDelayMs = Math.max(frameDelayMs, nowMs - this.lastFrameMs - this.framePeriodMs);
    return {
      frameDelayMs: Math.max(0, frameDelayMs),
      eventLoopLagMs: percentile(this.lags.map(([, v]) => v), 0.9),
    };
  }
}

/**
 * The degradation ladder with hysteresis: one step down after `degradeAfterMs` above
 * `degradeAboveMs`, one step up after `restoreAfterMs` below `restoreBelowMs`; a step up that is
 * followed by a step down before the next calm period doubles the wait for the next step up (so
 * a view that is too heavy is not retried every few seconds). `pin(level)` is the operator's
 * choice ("show the 3D view anyway"): it holds that level until `unpin()`.
 */
export class DegradationLadder {
  constructor(options = {}) {
    this.options = { ...LADDER_DEFAULTS, ...options };
    if (!(this.options.restoreBelowMs < this.options.degradeAboveMs)) {
      throw new Error("restoreBelowMs must be below degradeAboveMs (the hysteresis band)");
    }
    this.level = 0;
    this.pinned = null;
    this.restoreWaitMs = this.options.restoreAfterMs;
    this.overSinceMs = null;
    this.calmSinceMs = null;
    this.lastStepUpMs = null;
    this.changes = 0;
  }

  get step() {
    return LEVELS[this.level];
  }

  pin(level) {
    if (!Number.isInteger(level) || level < 0 || level >= LEVELS.length) {
      throw new Error(`level must be an integer in [0, ${LEVELS.length - 1}], got ${level}`);
    }
    this.pinned = level;
    this.level = level;
  }

  unpin() {
    this.pinned = null;
  }

  /** Feed the load (ms) at `nowMs`; returns true when the level changed. */
  update(loadMs, nowMs) {
    if (this.pinned !== null) return false;
    const o = this.options;
    if (loadMs > o.degradeAboveMs) {
      this.calmSinceMs = null;
      this.overSinceMs ??= nowMs;
      if (nowMs - this.overSinceMs >= o.degradeAfterMs && this.level < LEVELS.length - 1) {
        if (this.lastStepUpMs !== null) this.restoreWaitMs = Math.min(2 * this.restoreWaitMs, o.maxRestoreAfterMs);
        this.lastStepUpMs = null;
        return this.change(this.level + 1, nowMs);
      }
      return false;
    }
    this.overSinceMs = null;
    if (loadMs >= o.restoreBelowMs) {
      this.calmSinceMs = null; // inside the band: stay
      return false;
    }
    this.calmSinceMs ??= nowMs;
    if (this.level > 0 && nowMs - this.calmSinceMs >= this.restoreWaitMs) {
      this.lastStepUpMs = nowMs;
      return this.change(this.level - 1, nowMs);
    }
    if (this.lastStepUpMs !== null && nowMs - this.lastStepUpMs >= this.restoreWaitMs) {
      this.lastStepUpMs = null; // the step up held through a whole calm period: forgive
      this.restoreWaitMs = o.restoreAfterMs;
    }
    return false;
  }

  change(level, nowMs) {
    this.level = level;
    this.overSinceMs = null;
    this.calmSinceMs = level > 0 ? nowMs : null;
    this.changes += 1;
    return true;
  }
}

/** The notice for a level (null at full). */
export function loadNotice(level) {
  const step = LEVELS[level];
  if (step.name === "full") return null;
  if (step.scenePaused) {
    return "This computer is too slow to draw the 3D view and keep control on time: the 3D view and camera pictures are paused.";
  }
  return "This computer is busy: the 3D view is drawn at lower resolution and the cameras at a lower rate, to keep control on time.";
}

// ---------------------------------------------------------------------------- DOM glue

const SAMPLE_PERIOD_MS = 100; // the lag probe's timer
const REPORT_PERIOD_MS = 1000; // link reports to the station

function applySceneLevel(frame, step) {
  if (!frame) return;
  if (step.scenePaused) {
    if (frame.getAttribute("src") && frame.getAttribute("src") !== "about:blank") {
      frame.dataset.pausedSrc = frame.getAttribute("src");
      frame.setAttribute("src", "about:blank");
    }
    frame.dataset.paused = "true";
    frame.style.visibility = "hidden";
  } else {
    if (frame.dataset.pausedSrc) {
      frame.setAttribute("src", frame.dataset.pausedSrc);
      delete frame.dataset.pausedSrc;
    }
    frame.dataset.paused = "false";
    frame.style.visibility = "";
  }
  const scale = step.scenePaused ? 1 : step.sceneScale;
  // Fewer pixels to draw: the frame is laid out at `scale` of its box and scaled back up.
  frame.style.transformOrigin = "0 0";
  frame.style.width = scale === 1 ? "" : `${100 * scale}%`;
  frame.style.height = scale === 1 ? "" : `${100 * scale}%`;
  frame.style.transform = scale === 1 ? "" : `scale(${1 / scale})`;
}

/**
 * Measure this page's load, degrade the 3D view (`sceneFrame`, an iframe) and the camera panel
 * (`cameras.minFrameIntervalMs`), show a notice before `anchor`, and send a link report through
 * `link` (an OperatorLink) every second. `keepFull` (the page's `?degrade=off`) pins the full
 * view from the start, as the notice's button does. Returns {monitor, ladder, stats()}.
 */
export function mountLoadMonitor({ sceneFrame, cameras, link, anchor, ladderOptions = {}, keepFull = false }) {
  const monitor = new LoadMonitor();
  const ladder = new DegradationLadder(ladderOptions);
  if (keepFull) ladder.pin(0);
  let overloaded = false; // while pinned: would the ladder have stepped down? (the notice says so)
  const notice = document.createElement("div");
  notice.id = "load-notice";
  notice.className = "banner warn";
  notice.hidden = true;
  notice.setAttribute("role", "status");
  notice.innerHTML = '<span class="load-text"></span> <button type="button" class="load-override"></button>';
  anchor.before(notice);
  const button = notice.querySelector(".load-override");
  button.addEventListener("click", () => {
    if (ladder.pinned === null) ladder.pin(0);
    else ladder.unpin();
    apply();
    button.blur();
  });

  function apply() {
    const step = ladder.step;
    applySceneLevel(sceneFrame, step);
    if (cameras) cameras.minFrameIntervalMs = step.cameraIntervalMs;
    document.body.dataset.loadLevel = step.name;
    const text = ladder.pinned !== null ? null : loadNotice(ladder.level);
    notice.hidden = ladder.pinned !== null ? !overloaded : text === null;
    notice.querySelector(".load-text").textContent =
      ladder.pinned !== null ? "Full 3D view kept on your request: control may be late on this computer." : text || "";
    button.textContent = ladder.pinned !== null ? "Let the page decide" : "Show the full 3D view anyway";
  }

  const onFrame = (t) => {
    monitor.frame(t);
    requestAnimationFrame(onFrame);
  };
  requestAnimationFrame(onFrame);
  document.addEventListener("visibilitychange", () => monitor.resetFrames());

  let dueMs = performance.now() + SAMPLE_PERIOD_MS;
  setInterval(() => {
    const now = performance.now();
    monitor.timer(dueMs, now);
    dueMs = Math.max(dueMs + SAMPLE_PERIOD_MS, now); // a late timer does not accumulate debt
    if (document.visibilityState !== "visible") return; // hidden pages have throttled timers
    const s = monitor.stats(now);
    const loadMs = Math.max(s.frameDelayMs, s.eventLoopLagMs);
    const wasOverloaded = overloaded;
    overloaded = loadMs > ladder.options.degradeAboveMs;
    if (ladder.update(loadMs, now) || (ladder.pinned !== null && overloaded !== wasOverloaded)) apply();
  }, SAMPLE_PERIOD_MS);

  setInterval(() => {
    const s = monitor.stats(performance.now());
    link.sendLinkReport({ frameDelayMs: s.frameDelayMs, eventLoopLagMs: s.eventLoopLagMs, viewLevel: ladder.level });
  }, REPORT_PERIOD_MS);

  // mountScene sets the frame's src asynchronously: re-apply the level when it does.
  if (sceneFrame) new MutationObserver(() => ladder.step.scenePaused && applySceneLevel(sceneFrame, ladder.step)).observe(sceneFrame, { attributes: true, attributeFilter: ["src"] });
  apply();
  return { monitor, ladder, notice, stats: () => monitor.stats(performance.now()) };
}
