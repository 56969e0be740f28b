// Browser glue for the input devices: WebHID SpaceMouse, Gamepad API, keyboard listeners.
// The mapping itself lives in input.js (pure, unit-tested).

import {
  gamepadCommand,
  KeyboardState,
  newSpaceMouseState,
  parseSpaceMouseReport,
  spaceMouseCommand,
  SPACEMOUSE_VENDOR_IDS,
} from "./input.js";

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
