/**
 * /ws/telemetry client (issue 5, docs/api.md): JSON text frames
 *   {"type": "samples", "data": {"t_s": [...], "T_display_c": [...], ...}}
 *   {"type": "hello", columns, rate_hz, ...}   first, once
 *   {"type": "event", "event": name, ...}      contact, mode changes, safety trips
 *   {"type": "dropped", "frames": n}           this client read too slowly and lost n frames
 * and, after the hello, the server's recent history as ordinary sample frames.
 *
 * It reconnects with a capped back-off, counts what it received and what the server says
 * it dropped, and hands samples to a ColumnRing (no per-sample allocation on our side).
 */
import { wsUrl } from "./api.js";

export class Telemetry {
  /**
   * @param {{ring: import("./ring.js").ColumnRing, onEvent?: (ev: any) => void,
   *          onStatus?: (s: string) => void, rateHz?: number|null}} opts
   */
  constructor({ ring, onEvent, onStatus, rateHz = null }) {
    this.ring = ring;
    this.onEvent = onEvent || (() => {});
    this.onStatus = onStatus || (() => {});
    this.rateHz = rateHz;
    this.ws = null;
    this.closed = false;
    this.backoffMs = 250;
    this.frames = 0;
    this.samples = 0;
    this.droppedByServer = 0;
    this.hello = null;
    this.lastFrameAt = 0;
    this.epoch = 0; // bumped at each (re)connect: the plot resets its view
    // received-sample rate estimate (samples/s), exponentially smoothed over ~1 s
    this.rateEstimate = 0;
    this._rateT0 = performance.now();
    this._rateN = 0;
  }

  start() {
    this.closed = false;
    this._connect();
  }

  stop() {
    this.closed = true;
    if (this.ws) this.ws.close();
  }

  setRate(rateHz) {
    this.rateHz = rateHz;
    if (this.ws) this.ws.close(); // reconnects with the new decimation
  }

  _connect() {
    const q = this.rateHz ? `?rate=${encodeURIComponent(this.rateHz)}` : "";
    const ws = new WebSocket(wsUrl(`/ws/telemetry${q}`));
    this.ws = ws;
    this.onStatus("connecting");
    ws.onopen = () => {
      this.backoffMs = 250;
      this.epoch += 1;
      this.ring.clear();
      this.onStatus("live");
    };
    ws.onmessage = (msg) => this._onMessage(msg.data);
    ws.onclose = (ev) => {
      this.ws = null;
      if (this.closed) return;
      this.onStatus(ev.code === 4401 || ev.code === 1008 ? "unauthorized" : "disconnected");
      setTimeout(() => !this.closed && this._connect(), this.backoffMs);
      this.backoffMs = Math.min(5000, this.backoffMs * 2);
    };
  }

  _onMessage(raw) {
    if (typeof raw !== "string") return; // only the JSON format is used by the console
    let msg;
    try {
      msg = JSON.parse(raw);
    } catch {
      return;
    }
    this.frames += 1;
    this.lastFrameAt = performance.now();
    if (msg.type === "samples" || msg.type === "history") {
      const data = msg.data || {};
      const n = this.ring.push(data);
      this.samples += n;
      this._rateN += n;
      const now = performance.now();
      const dt = now - this._rateT0;
      if (dt >= 1000) {
        this.rateEstimate = (this._rateN * 1000) / dt;
        this._rateN = 0;
        this._rateT0 = now;
      }
    } else if (msg.type === "dropped") {
      // our queue on the server overflowed: `frames` frames were lost since the last notice
      this.droppedByServer += Number(msg.frames ?? msg.count ?? 0);
    } else if (msg.type === "hello") {
      this.hello = msg;
    } else {
      this.onEvent(msg);
    }
  }
}
