// Browser glue for the input devices: WebHID SpaceMouse, Gamepad API, keyboard listeners,
// WebXR controller. The mappings themselves live in input.js and xr.js (pure, unit-tested).

import {
  gamepadCommand,
  KeyboardState,
  newSpaceMouseState,
  parseSpaceMouseReport,
  spaceMouseCommand,
  SPACEMOUSE_VENDOR_IDS,
} from "./input.js";
import { readPose, XrControllerState } from "./xr.js";

const ZERO = Object.freeze({ twist: [0, 0, 0, 0, 0, 0], gripper: 0, gripperActive: false });

export class SpaceMouseSource {
  constructor(getFullScale) {
    this.getFullScale = getFullScale;
    this.device = null;
    this.state = newSpaceMouseState();
    this.onChange = () => {};
    this.handleReport = (event) =>
      parseSpaceMouseReport(this.state, event.reportId, event.data, this.getFullScale());
  }

  static get supported() {
    return typeof navigator !== "undefined" && "hid" in navigator;
  }

  get name() {
    return this.device ? this.device.productName || "SpaceMouse" : null;
  }

  /** Re-open a device the user granted before (no gesture needed). */
  async restore() {
    if (!SpaceMouseSource.supported) return;
    const devices = await navigator.hid.getDevices();
    const known = devices.find((d) => SPACEMOUSE_VENDOR_IDS.includes(d.vendorId));
    if (known) await this.open(known);
  }

  /** Must run inside a user gesture (a click): shows the browser's device picker. */
  async request() {
    const filters = SPACEMOUSE_VENDOR_IDS.map((vendorId) => ({ vendorId }));
    const [device] = await navigator.hid.requestDevice({ filters });
    if (device) await this.open(device);
  }

  async open(device) {
    if (!device.opened) await device.open();
    this.device = device;
    this.state = newSpaceMouseState();
    device.addEventListener("inputreport", this.handleReport);
    navigator.hid.addEventListener("disconnect", (event) => {
      if (event.device === this.device) {
        this.device = null;
        this.state = newSpaceMouseState();
        this.onChange();
      }
    });
    this.onChange();
  }

  command() {
    return this.device ? spaceMouseCommand(this.state) : ZERO;
  }

  /** Forget the last reading (the device sends nothing while the cap rests). */
  clear() {
    this.state = { ...newSpaceMouseState(), reports: this.state.reports };
  }
}

export class GamepadSource {
  constructor() {
    this.index = null;
    this.name = null;
  }

  poll() {
    const pads = typeof navigator !== "undefined" && navigator.getGamepads ? navigator.getGamepads() : [];
    const pad = [...pads].find((p) => p && p.connected) || null;
    this.index = pad ? pad.index : null;
    this.name = pad ? pad.id : null;
    return pad;
  }

  command() {
    const pad = this.poll();
    return pad ? gamepadCommand(pad.axes, pad.buttons) : ZERO;
  }
}

/** Keyboard listeners on `target`; `onRelease` runs when focus or visibility is lost. */
export class KeyboardSource {
  constructor(target, onRelease) {
    this.state = new KeyboardState();
    this.lastEventMs = 0; // epoch ms of the last key event we handled
    this.lastDownMs = 0; // ... of the last fresh key-down (bench/browser_latency.py reads it)
    const ignore = (event) => event.target && ["INPUT", "SELECT", "TEXTAREA"].includes(event.target.tagName);
    target.addEventListener("keydown", (event) => {
      if (ignore(event) || event.ctrlKey || event.metaKey || event.altKey) return;
      if (this.state.keyDown(event.code, event.repeat)) {
        event.preventDefault();
        this.lastEventMs = performance.timeOrigin + event.timeStamp;
        if (!event.repeat) this.lastDownMs = this.lastEventMs;
      }
    });
    target.addEventListener("keyup", (event) => {
      if (this.state.keyUp(event.code)) {
        event.preventDefault();
        this.lastEventMs = performance.timeOrigin + event.timeStamp;
      }
    });
    const release = () => {
      this.state.clear();
      onRelease();
    };
    globalThis.addEventListener("blur", release);
    document.addEventListener("visibilitychange", () => {
      if (document.visibilityState !== "visible") release();
    });
  }

  command(level) {
    return this.state.command(level);
  }
}

/**
 * A VR controller through WebXR: an immersive-vr session when the browser offers one, else an
 * inline session. Each XR frame reads the first tracked controller's grip pose and buttons
 * (the right hand's when there are two) into an XrControllerState (xr.js: hold the grip to
 * intervene). The headset shows a plain dark room: watch the page's camera views and 3D view
 * on a screen, or use the headset's passthrough.
 */
export class XrControllerSource {
  constructor(getSettings, onChange = () => {}) {
    this.getSettings = getSettings;
    this.onChange = onChange;
    this.state = new XrControllerState();
    this.session = null;
    this.space = null;
    this.mode = null;
    this.gl = null;
    this.controller = null; // the input source's name ("right" / "left" / profile)
    this.onFrame = (time, frame) => this.frame(frame);
  }

  static get supported() {
    return typeof navigator !== "undefined" && Boolean(navigator.xr);
  }

  get name() {
    if (!this.session) return null;
    const hand = this.controller ? `, ${this.controller} controller` : ", no controller seen";
    return `${this.mode}${hand}${this.state.engaged ? " · grip held" : ""}`;
  }

  /** True while the session is shown to the user (its input then counts even if the page is blurred). */
  get visible() {
    return this.session !== null && (this.session.visibilityState ?? "visible") === "visible";
  }

  /** Must run inside a user gesture (a click). */
  async start() {
    if (this.session) return;
    const immersive = await navigator.xr.isSessionSupported("immersive-vr").catch(() => false);
    this.mode = immersive ? "immersive-vr" : "inline";
    const session = await navigator.xr.requestSession(this.mode, immersive ? { optionalFeatures: ["local-floor"] } : {});
    this.session = session;
    session.addEventListener("end", () => this.ended(session));
    session.addEventListener("visibilitychange", () => {
      if (!this.visible) this.state.clear();
      this.onChange();
    });
    try {
      if (immersive) this.attachLayer(session);
      this.space = await this.referenceSpace(session, immersive ? ["local-floor", "local"] : ["viewer"]);
    } catch (err) {
      await session.end().catch(() => {}); // a session we cannot read must not stay open
      this.ended(session);
      throw err;
    }
    session.requestAnimationFrame(this.onFrame);
    this.onChange();
  }

  async referenceSpace(session, kinds) {
    for (const kind of kinds) {
      try {
        return await session.requestReferenceSpace(kind);
      } catch {}
    }
    throw new Error(`no reference space among ${kinds.join(", ")}`);
  }

  attachLayer(session) {
    const canvas = document.createElement("canvas");
    this.gl = canvas.getContext("webgl", { xrCompatible: true });
    session.updateRenderState({ baseLayer: new XRWebGLLayer(session, this.gl) });
  }

  frame(frame) {
    const session = this.session;
    if (!session || frame.session !== session) return;
    session.requestAnimationFrame(this.onFrame);
    const sources = [...session.inputSources].filter((s) => s.gripSpace && s.gamepad);
    const source = sources.find((s) => s.handedness === "right") || sources[0] || null;
    this.controller = source ? source.handedness || "tracked" : null;
    if (source) {
      const pose = frame.getPose(source.gripSpace, this.space);
      const t = pose && !pose.emulatedPosition ? pose.transform : null;
      const reading = t ? readPose([t.position.x, t.position.y, t.position.z], [t.orientation.x, t.orientation.y, t.orientation.z, t.orientation.w]) : null;
      this.state.update(reading, [...source.gamepad.buttons], performance.now());
    }
    this.clearLayer(session);
  }

  clearLayer(session) {
    const layer = session.renderState && session.renderState.baseLayer;
    if (!this.gl || !layer) return;
    this.gl.bindFramebuffer(this.gl.FRAMEBUFFER, layer.framebuffer);
    this.gl.clearColor(0.12, 0.14, 0.16, 1);
    this.gl.clear(this.gl.COLOR_BUFFER_BIT);
  }

  ended(session) {
    if (session !== this.session) return;
    this.session = null;
    this.controller = null;
    this.state.clear();
    this.onChange();
  }

  async stop() {
    if (this.session) await this.session.end();
  }

  command() {
    if (!this.visible) return ZERO;
    const s = this.getSettings();
    return this.state.command(performance.now(), { fullScaleM: s.xrFullScaleM, fullScaleRad: s.xrFullScaleRad });
  }
}
