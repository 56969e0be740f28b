// The operator websocket: connect with the session token, decode frames, measure quality.

import { decodeFrame, encodeLinkReport, encodeOperatorCommand, encodeOperatorInput, ProtocolError } from "./protocol.js";

export const CLOSE_POLICY_VIOLATION = 1008;
export const CLOSE_SESSION_ENDED = 4401; // the operator session was revoked or expired

/** Epoch milliseconds with sub-millisecond resolution (comparable with the server's clock). */
export function nowMs() {
  return performance.timeOrigin + performance.now();
}

/** The client_time_ms a ping carried, from the server's `Ack(detail="pong <ms>")`; else null. */
export function pongTimeMs(ack) {
  const match = /^pong (-?[0-9.eE+-]+)$/.exec(ack.detail || "");
  if (!match) return null;
  const ms = Number(match[1]);
  return Number.isFinite(ms) && ms > 0 ? ms : null;
}

function median(values) {
  if (values.length === 0) return null;
  const sorted = [...values].sort((a, b) => a - b);
  return sorted[Math.floor(sorted.length / 2)];
}

/** Round-trip and drop statistics from snapshots and echoed input sequence numbers. */
export class LinkQuality {
  constructor(windowSize = 64) {
    this.windowSize = windowSize;
    this.sentAtBySeq = new Map();
    this.rttMs = []; // ping -> pong round trips
    this.inputEchoMs = []; // input sent -> a snapshot saying the loop applied it
    this.lastTick = null;
    this.snapshots = 0;
    this.droppedTicks = 0;
  }

  inputSent(seq, atMs) {
    this.sentAtBySeq.set(seq, atMs);
    if (this.sentAtBySeq.size > 512) this.sentAtBySeq.delete(this.sentAtBySeq.keys().next().value);
  }

  addRtt(ms) {
    this.push(this.rttMs, ms);
  }

  push(list, ms) {
    if (!Number.isFinite(ms) || ms < 0) return;
    list.push(ms);
    if (list.length > this.windowSize) list.shift();
  }

  /** Called per snapshot; counts ticks that never arrived and measures input round trips. */
  snapshot(tick, lastInputSeq, atMs) {
    this.snapshots += 1;
    if (this.lastTick !== null && tick > this.lastTick + 1) this.droppedTicks += tick - this.lastTick - 1;
    if (this.lastTick === null || tick > this.lastTick) this.lastTick = tick;
    const sentAt = this.sentAtBySeq.get(lastInputSeq);
    if (sentAt !== undefined) {
      this.push(this.inputEchoMs, atMs - sentAt);
      this.sentAtBySeq.delete(lastInputSeq);
    }
  }

  get medianRttMs() {
    return median(this.rttMs);
  }

  /** The least delayed recent round trip (the station's clock-offset estimate uses it). */
  get minRttMs() {
    return this.rttMs.length ? Math.min(...this.rttMs) : null;
  }

  /** Input sent -> snapshot of the tick that applied it (includes waiting for the tick). */
  get medianInputEchoMs() {
    return median(this.inputEchoMs);
  }

  get dropFraction() {
    const total = this.snapshots + this.droppedTicks;
    return total ? this.droppedTicks / total : 0;
  }
}

/**
 * OperatorLink: one websocket to /ws/operator. Callbacks: onState(snapshot), onError(error
 * frame), onStatus({state, detail}), onAck(ack) for acks other than pongs. Reconnects with
 * backoff unless the server refused the token (close 1008) or ended the session (close 4401:
 * revoked or expired; the status detail says which, the page shows it and does not retry).
 */
export class OperatorLink {
  constructor(url, { onState, onError, onStatus, onAck } = {}) {
    this.url = url;
    this.onState = onState ?? (() => {});
    this.onError = onError ?? (() => {});
    this.onStatus = onStatus ?? (() => {});
    this.onAck = onAck ?? (() => {});
    this.quality = new LinkQuality();
    this.ws = null;
    this.seq = 0;
    this.refused = false;
    this.closedByUser = false;
    this.backoffMs = 500;
    this.framesSent = 0;
  }

  get open() {
    return this.ws !== null && this.ws.readyState === WebSocket.OPEN;
  }

  connect() {
    this.closedByUser = false;
    this.onStatus({ state: "connecting", detail: "" });
    const ws = new WebSocket(this.url);
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = () => {
      this.backoffMs = 500;
      this.onStatus({ state: "open", detail: "" });
    };
    ws.onmessage = (event) => this.handleFrame(event.data);
    ws.onclose = (event) => {
      if (this.ws !== ws) return;
      this.ws = null;
      if (event.code === CLOSE_POLICY_VIOLATION) {
        this.refused = true;
        this.onStatus({ state: "refused", detail: event.reason || "the server refused this session link" });
        return;
      }
      if (event.code === CLOSE_SESSION_ENDED) {
        this.refused = true;
        this.onStatus({ state: "refused", detail: event.reason || "operator session ended (revoked or expired)" });
        return;
      }
      this.onStatus({ state: "closed", detail: `code ${event.code}` });
      if (!this.closedByUser) {
        setTimeout(() => this.connect(), this.backoffMs);
        this.backoffMs = Math.min(this.backoffMs * 2, 5000);
      }
    };
  }

  handleFrame(data) {
    if (!(data instanceof ArrayBuffer)) return;
    let frame;
    try {
      frame = decodeFrame(data);
    } catch (err) {
      if (err instanceof ProtocolError) {
        this.onError({ code: "malformed_frame", message: err.message });
        return;
      }
      throw err;
    }
    const atMs = nowMs();
    if (frame.type === "state") {
      this.quality.snapshot(frame.tick, frame.last_input_seq, atMs);
      this.onState(frame, atMs);
    } else if (frame.type === "error") {
      this.onError(frame);
    } else if (frame.type === "ack") {
      const sentAt = pongTimeMs(frame);
      if (sentAt !== null) this.quality.addRtt(atMs - sentAt);
      else this.onAck(frame);
    }
  }

  sendInput({ twist, gripper, gripperActive }) {
    if (!this.open) return false;
    const clientTimeMs = nowMs();
    const seq = this.seq++;
    this.ws.send(encodeOperatorInput({ seq, twist, gripper, gripperActive, clientTimeMs }));
    this.quality.inputSent(seq, clientTimeMs);
    this.framesSent += 1;
    return true;
  }

  /** This page's frame delay, timer lag and view level, with its median round trip (load_monitor.js). */
  sendLinkReport({ frameDelayMs = 0, eventLoopLagMs = 0, viewLevel = 0 }) {
    if (!this.open) return false;
    const rttMs = this.quality.medianRttMs ?? 0;
    const rttMinMs = this.quality.minRttMs ?? 0;
    this.ws.send(encodeLinkReport({ clientTimeMs: nowMs(), rttMs, rttMinMs, frameDelayMs, eventLoopLagMs, viewLevel }));
    return true;
  }

  sendCommand(action) {
    if (!this.open) return false;
    this.ws.send(encodeOperatorCommand(action, nowMs()));
    return true;
  }

  close() {
    this.closedByUser = true;
    if (this.ws) this.ws.close(1000, "page closed");
  }
}
