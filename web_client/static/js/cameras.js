// Camera views: one websocket (/ws/cameras) with each camera's newest JPEG, a tile per camera
// with the age of what it shows, greyed out with "STALE 0.8 s" or "LOST" when the station says
// the camera is stale (the same rule as its hold) or not streaming. Wire format:
// server/lab/camera_stream.py. The pure parts (frame parsing, per-camera state, the badge) run
// in node's tests; CameraPanel is the DOM glue.

export const WIRE_VERSION = 1;
export const HEADER_BYTES = 24; // FRAME_HEADER.size
export const STALL_MS = 1000; // no word about a camera for this long: shown stale
const RATE_WINDOW_MS = 2000;

/** The header fields and JPEG bytes of one binary frame message (an ArrayBuffer). */
export function parseCameraFrame(buffer) {
  if (!(buffer instanceof ArrayBuffer) || buffer.byteLength < HEADER_BYTES) {
    throw new Error(`a camera frame has at least ${HEADER_BYTES} bytes`);
  }
  const view = new DataView(buffer);
  const version = view.getUint8(0);
  const headerBytes = view.getUint16(2, true);
  if (version !== WIRE_VERSION || headerBytes < HEADER_BYTES || headerBytes > buffer.byteLength) {
    throw new Error(`unknown camera frame header (version ${version}, ${headerBytes} bytes)`);
  }
  return {
    slot: view.getUint8(1),
    index: view.getUint32(4, true),
    seq: view.getUint32(8, true),
    ageMs: view.getFloat32(12, true),
    width: view.getUint16(16, true),
    height: view.getUint16(18, true),
    encodeMs: view.getFloat32(20, true),
    jpeg: new Uint8Array(buffer, headerBytes),
  };
}

function newView(name) {
  return {
    name,
    kind: "waiting", // live | stale | lost | waiting (no word yet)
    state: "",
    reason: "",
    ageS: null, // the camera's newest frame's age at updatedAtMs [s]
    updatedAtMs: null,
    index: null, // the shown frame's index
    frameAgeMs: null, // ... its age when it arrived
    frameAtMs: null,
    frames: 0,
    arrivals: [],
  };
}

/** What the page knows of each camera, from hello, status and frame messages. */
export class CameraStreamState {
  constructor() {
    this.names = [];
    this.views = new Map();
    this.staleLimitS = null;
    this.maxFps = null;
  }

  hello(message) {
    this.names = Array.isArray(message.cameras) ? message.cameras.map(String) : [];
    this.staleLimitS = Number.isFinite(message.stale_limit_s) ? message.stale_limit_s : null;
    this.maxFps = Number.isFinite(message.max_fps) ? message.max_fps : null;
    this.views = new Map(this.names.map((name) => [name, newView(name)])); // a new connection: start over
  }

  status(message, nowMs) {
    for (const entry of Array.isArray(message.cameras) ? message.cameras : []) {
      const view = this.views.get(entry.name);
      if (!view) continue;
      view.kind = ["live", "stale", "lost"].includes(entry.kind) ? entry.kind : "lost";
      view.state = String(entry.state || "");
      view.reason = String(entry.reason || "");
      view.ageS = Number.isFinite(entry.age_s) ? entry.age_s : null;
      view.updatedAtMs = nowMs;
    }
  }

  /** A frame arrived (header from parseCameraFrame); returns its camera's view, or null. */
  frame(header, nowMs) {
    const view = this.views.get(this.names[header.slot]);
    if (!view) return null;
    view.index = header.index;
    view.frameAgeMs = header.ageMs;
    view.frameAtMs = nowMs;
    view.frames += 1;
    view.arrivals.push(nowMs);
    while (view.arrivals.length && view.arrivals[0] < nowMs - RATE_WINDOW_MS) view.arrivals.shift();
    view.ageS = header.ageMs / 1000; // a frame is the freshest word about its camera
    view.updatedAtMs = nowMs;
    if (this.staleLimitS !== null) view.kind = view.ageS > this.staleLimitS ? "stale" : "live";
    return view;
  }

  /** Frames per second that reached the page over the last two seconds. */
  rateHz(name, nowMs) {
    const view = this.views.get(name);
    if (!view) return 0;
    const recent = view.arrivals.filter((t) => t >= nowMs - RATE_WINDOW_MS);
    return recent.length / (RATE_WINDOW_MS / 1000);
  }
}

/**
 * How a camera's tile looks now: {kind, text, detail}. kind: live (text = age of the frame
 * shown), stale ("STALE 0.8 s": the camera's newest frame is that old, or nothing was heard of
 * it for STALL_MS), lost ("LOST": not streaming, or no connection), waiting (no word yet).
 */
export function cameraBadge(view, nowMs, linkOpen) {
  if (!linkOpen) return { kind: "lost", text: "LOST", detail: "no connection to the station's cameras" };
  if (view.kind === "lost") return { kind: "lost", text: "LOST", detail: view.reason || view.state || "not streaming" };
  if (view.updatedAtMs === null) return { kind: "waiting", text: "waiting…", detail: "" };
  const sinceMs = Math.max(0, nowMs - view.updatedAtMs);
  const ageS = (view.ageS ?? 0) + sinceMs / 1000;
  if (view.kind === "stale" || sinceMs > STALL_MS) {
    return { kind: "stale", text: `STALE ${ageS.toFixed(1)} s`, detail: view.reason || "no new frames" };
  }
  if (view.frameAtMs === null) return { kind: "waiting", text: "waiting…", detail: "" };
  const shownMs = view.frameAgeMs + Math.max(0, nowMs - view.frameAtMs);
  return { kind: "live", text: `${Math.round(shownMs)} ms`, detail: "" };
}

// ------------------------------------------------------------------------------ DOM glue

export const CLOSE_NO_CAMERAS = 1000;
const REFUSED = new Set([1008, 4401]);

/** The camera card: connects, shows a tile per camera, acknowledges each frame once shown. */
export class CameraPanel {
  constructor(url, container, { onHello = () => {} } = {}) {
    this.url = url;
    this.container = container;
    this.onHello = onHello;
    this.state = new CameraStreamState();
    this.tiles = new Map();
    this.ws = null;
    this.open = false;
    this.finished = false; // refused, or a station without cameras: no reconnects
    this.backoffMs = 500;
    this.decodeErrors = 0;
    this.minFrameIntervalMs = 0; // load_monitor.js: skip frames sooner than this per camera (Infinity: paused)
    this.skippedFrames = 0;
  }

  connect() {
    const ws = new WebSocket(this.url);
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = () => {
      this.open = true;
      this.backoffMs = 500;
    };
    ws.onmessage = (event) => this.handle(event.data);
    ws.onclose = (event) => {
      if (this.ws !== ws) return;
      this.open = false;
      this.ws = null;
      if (REFUSED.has(event.code) || (event.code === CLOSE_NO_CAMERAS && this.state.names.length === 0)) {
        this.finished = true;
      } else {
        setTimeout(() => this.connect(), this.backoffMs);
        this.backoffMs = Math.min(2 * this.backoffMs, 5000);
      }
      this.render();
    };
  }

  handle(data) {
    const nowMs = performance.now();
    if (typeof data === "string") {
      let message;
      try {
        message = JSON.parse(data);
      } catch {
        return;
      }
      if (message.type === "hello") {
        this.state.hello(message);
        this.buildTiles();
        this.onHello(this.state.names);
      } else if (message.type === "status") {
        this.state.status(message, nowMs);
      }
      this.render();
      return;
    }
    let header;
    try {
      header = parseCameraFrame(data);
    } catch {
      this.decodeErrors += 1;
      return;
    }
    const view = this.state.frame(header, nowMs);
    const tile = view && this.tiles.get(view.name);
    if (!tile) return this.ack(header.seq);
    if (nowMs - (tile.shownAtMs ?? -Infinity) < this.minFrameIntervalMs) {
      this.skippedFrames += 1; // not decoded: a slow page saves the work (acked, so the stream goes on)
      return this.ack(header.seq);
    }
    tile.shownAtMs = nowMs;
    this.show(tile, header).finally(() => this.ack(header.seq));
  }

  async show(tile, header) {
    const url = URL.createObjectURL(new Blob([header.jpeg], { type: "image/jpeg" }));
    const image = new Image();
    image.src = url;
    try {
      await image.decode();
      tile.img.src = url;
      const aspect = `${header.width} / ${header.height}`;
      if (tile.frame.style.aspectRatio !== aspect) tile.frame.style.aspectRatio = aspect;
      if (tile.url) URL.revokeObjectURL(tile.url);
      tile.url = url;
      tile.root.dataset.index = String(header.index);
      tile.root.dataset.frames = String(Number(tile.root.dataset.frames || 0) + 1);
    } catch {
      URL.revokeObjectURL(url);
      this.decodeErrors += 1;
    }
    this.render();
  }

  ack(seq) {
    if (this.ws && this.ws.readyState === WebSocket.OPEN) this.ws.send(JSON.stringify({ ack: seq }));
  }

  buildTiles() {
    this.container.replaceChildren();
    this.tiles.clear();
    for (const name of this.state.names) {
      const root = document.createElement("figure");
      root.className = "camera-tile";
      root.dataset.camera = name;
      root.innerHTML =
        '<div class="camera-frame"><img alt=""><div class="camera-overlay"></div></div>' +
        '<figcaption><b class="camera-name"></b> <span class="camera-age"></span> <span class="camera-rate"></span></figcaption>';
      root.querySelector(".camera-name").textContent = name;
      root.querySelector("img").alt = `${name} camera`;
      this.container.appendChild(root);
      this.tiles.set(name, {
        root,
        frame: root.querySelector(".camera-frame"),
        img: root.querySelector("img"),
        overlay: root.querySelector(".camera-overlay"),
        age: root.querySelector(".camera-age"),
        rate: root.querySelector(".camera-rate"),
        url: null,
      });
    }
  }

  /** Refresh every tile's badge (called on messages and by the page's timer). */
  render() {
    const nowMs = performance.now();
    for (const [name, tile] of this.tiles) {
      const view = this.state.views.get(name);
      const badge = cameraBadge(view, nowMs, this.open);
      tile.root.dataset.kind = badge.kind;
      const overlay = badge.kind === "live" ? "" : badge.text;
      if (tile.overlay.textContent !== overlay) tile.overlay.textContent = overlay;
      tile.overlay.title = badge.detail;
      const age = badge.kind === "live" ? `age ${badge.text}` : badge.detail;
      if (tile.age.textContent !== age) tile.age.textContent = age;
      const rate = `${this.state.rateHz(name, nowMs).toFixed(0)} Hz`;
      if (tile.rate.textContent !== rate) tile.rate.textContent = rate;
    }
  }
}
