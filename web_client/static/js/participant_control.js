// Driving the robot from the participant page, with the operator page's pieces: the devices
// (devices.js), the input mapping (input.js), the websocket (connection.js), the hold banner and
// alpha bars (display.js), the camera views (cameras.js) and the load monitor (load_monitor.js).
// The participant API hands out the operator-session token (docs/user-study.md, "How the page
// drives the robot"); trials are started and stopped through that API, never over the socket.

import { holdBanner, updateAlphaBars } from "./display.js";
import { CameraPanel } from "./cameras.js";
import { GamepadSource, KeyboardSource, SpaceMouseSource, XrControllerSource } from "./devices.js";
import { combineTwists, normaliseSettings, shapeTwist } from "./input.js";
import { OperatorLink } from "./connection.js";
import { mountLoadMonitor } from "./load_monitor.js";

const SETTINGS_KEY = "blendagger.inputSettings.v1"; // shared with the operator page
const INPUT_RATE_HZ = 60; // input sampling has its own timer, never behind rendering
const PING_PERIOD_MS = 1000;
const CAMERA_BADGE_PERIOD_MS = 100;
const CLAIM_GRACE_MS = 1500;
const ZERO = Object.freeze({ twist: [0, 0, 0, 0, 0, 0], gripper: 0, gripperActive: false });

function loadSettings() {
  try {
    return normaliseSettings(JSON.parse(localStorage.getItem(SETTINGS_KEY) || "{}"));
  } catch {
    return normaliseSettings({});
  }
}

/** Every input device of the page, combined as the operator page combines them. */
export class InputSources {
  constructor() {
    this.settings = loadSettings();
    this.spaceMouse = new SpaceMouseSource(() => this.settings.spacemouseFullScale);
    this.gamepad = new GamepadSource();
    this.keyboard = new KeyboardSource(globalThis, () => this.onRelease());
    this.xr = new XrControllerSource(() => this.settings);
    this.onRelease = () => {};
    this.spaceMouse.restore().catch(() => {});
  }

  static focused() {
    return document.visibilityState === "visible" && document.hasFocus();
  }

  /** The combined command now: devices count while the page has focus, VR while it is shown. */
  command() {
    const focused = InputSources.focused();
    const sources = focused
      ? [this.spaceMouse.command(), this.gamepad.command(), this.keyboard.command(this.settings.keyboardLevel)]
      : [];
    if (this.xr.visible) sources.push(this.xr.command());
    const twist = shapeTwist(combineTwists(sources.map((s) => s.twist)), this.settings);
    const gripperSource = sources.find((s) => s.gripperActive);
    return { twist, gripper: gripperSource ? gripperSource.gripper : 0, gripperActive: Boolean(gripperSource) };
  }

  /** What each device says now, for the device check: {device: true when it is being used}. */
  activity() {
    const moving = (c) => c.twist.some((v) => Math.abs(v) > 0.05) || c.gripperActive;
    return {
      keyboard: this.keyboard.state.active,
      gamepad: Boolean(this.gamepad.poll()) && moving(this.gamepad.command()),
      spacemouse: Boolean(this.spaceMouse.device) && moving(this.spaceMouse.command()),
      vr_controller: Boolean(this.xr.session) && moving(this.xr.command()),
    };
  }
}

/**
 * One connection to the station for the participant: claims control once the socket opens (and
 * again after a reconnect), streams input at INPUT_RATE_HZ while it controls, shows the alpha
 * bars, the hold banner, the cameras and the 3D view (degraded on a slow computer).
 */
export class DriveSession {
  constructor({ wsUrl, cameraUrl, sceneUrl, sources, elements }) {
    this.sources = sources;
    this.el = elements;
    this.lastState = null;
    this.claimSentAtMs = -Infinity;
    this.timers = [];
    this.link = new OperatorLink(wsUrl, {
      onState: (state) => this.onState(state),
      onStatus: ({ state, detail }) => {
        this.el.status.dataset.state = state;
        this.el.status.textContent = state === "open" ? "connected" : `${state}${detail ? `: ${detail}` : ""}`;
        if (state === "open") this.claim();
      },
      onError: (error) => {
        this.el.error.textContent = `${error.code}: ${error.message}`;
      },
    });
    this.cameras = cameraUrl ? new CameraPanel(cameraUrl, this.el.cameras, { onHello: (names) => (this.el.cameraCard.hidden = names.length === 0) }) : null;
    this.sceneUrl = sceneUrl;
    sources.onRelease = () => this.sendZero();
  }

  start() {
    this.link.connect();
    if (this.cameras) this.cameras.connect();
    if (this.sceneUrl && this.el.sceneFrame) {
      this.el.sceneFrame.src = this.sceneUrl;
      this.el.sceneFrame.hidden = false;
    }
    this.load = mountLoadMonitor({
      sceneFrame: this.el.sceneFrame,
      cameras: this.cameras,
      link: this.link,
      anchor: this.el.noticeAnchor,
      keepFull: new URLSearchParams(location.search).get("degrade") === "off",
    });
    this.timers.push(setInterval(() => this.tick(), 1000 / INPUT_RATE_HZ));
    this.timers.push(setInterval(() => this.link.sendCommand("ping"), PING_PERIOD_MS));
    if (this.cameras) this.timers.push(setInterval(() => this.cameras.render(), CAMERA_BADGE_PERIOD_MS));
  }

  claim() {
    this.claimSentAtMs = performance.now();
    this.link.sendCommand("claim");
  }

  get controlling() {
    return Boolean(this.lastState && this.lastState.you_control) || performance.now() - this.claimSentAtMs < CLAIM_GRACE_MS;
  }

  tick() {
    const command = this.sources.command();
    this.lastCommand = command;
    if (this.link.open && this.controlling) this.link.sendInput(command);
  }

  sendZero() {
    this.sources.spaceMouse.clear();
    if (this.link.open && this.controlling) this.link.sendInput(ZERO);
  }

  onState(state) {
    const first = this.lastState === null;
    this.lastState = state;
    if (first || !this.renderQueued) {
      this.renderQueued = true;
      requestAnimationFrame(() => this.render());
    }
  }

  render() {
    this.renderQueued = false;
    const s = this.lastState;
    if (!s) return;
    updateAlphaBars(this.el.bars, s.group_names, s.alpha, s.intervening);
    document.body.dataset.youControl = String(Boolean(s.you_control));
    document.body.dataset.episode = s.episode_state;
    const hold = holdBanner(s);
    this.el.holdBanner.hidden = hold === null || hold.kind === "idle";
    if (hold !== null) {
      this.el.holdBanner.dataset.kind = hold.kind;
      this.el.holdTitle.textContent = hold.title;
      this.el.holdReason.textContent = hold.text;
    }
  }

  stop() {
    this.sendZero();
    if (this.link.open) this.link.sendCommand("release");
    for (const t of this.timers) clearInterval(t);
    this.timers = [];
    this.link.close();
    if (this.cameras && this.cameras.ws) {
      const ws = this.cameras.ws;
      this.cameras.ws = null; // its close handler then neither reconnects nor touches the panel
      ws.close();
    }
  }
}
