/**
 * The console's two live plots (uPlot): display vs robot temperature, master vs slave flux.
 *
 * Frames are drawn on requestAnimationFrame, at most once per screen refresh and only when
 * new samples arrived, from zero-copy views of the ColumnRing — so the plots keep up with
 * the loop's full rate without growing memory. Three views:
 *   live    the newest `windowS` seconds, following the stream;
 *   paused  a snapshot of the whole buffer (one copy taken at pause) to scroll and zoom in;
 *   replay  a stored trial's samples fetched from the server.
 * Dragging across a plot zooms into that time range (and pauses); double-click goes back
 * to the full window.
 */
import uPlot from "uplot";
import { Decimator } from "./decimate.js";
import { ColumnRing } from "./ring.js";

const TEMP_SERIES = [
  { key: "T_display_c", label: "display (master) °C", stroke: "#ff8a3d", width: 2 },
  { key: "T_robot_c", label: "robot (slave) °C", stroke: "#3db5ff", width: 2 },
  { key: "T_finger_c", label: "finger °C", stroke: "#c98cff", width: 1, dash: [4, 4] },
  { key: "T_object_c", label: "object °C", stroke: "#7bd88f", width: 1, dash: [4, 4] },
];
const FLUX_SERIES = [
  { key: "phi_master_w", label: "master flux W", stroke: "#ff8a3d", width: 2 },
  { key: "phi_slave_w", label: "slave flux W", stroke: "#3db5ff", width: 2 },
];

const PLOT_HEIGHT = 280;
const MIN_FRAME_MS = 1000 / 30 - 2; // ~30 frames/s at most (a little slack for rAF jitter)

/** Every column the plots need from the stream. */
export const PLOT_COLUMNS = ["t_s", "contact", ...TEMP_SERIES.map((s) => s.key), ...FLUX_SERIES.map((s) => s.key)];

/** uPlot hook: shade the background where the slave is in contact. */
function contactShading(getContact) {
  return {
    hooks: {
      drawClear: [
        (u) => {
          const xs = u.data[0];
          const contact = getContact();
          if (!contact || !xs || xs.length === 0) return;
          const { ctx } = u;
          const { top, height } = u.bbox;
          ctx.save();
          ctx.fillStyle = "rgba(123, 216, 143, 0.10)";
          let start = -1;
          const n = Math.min(xs.length, contact.length);
          for (let i = 0; i <= n; i++) {
            const on = i < n && contact[i] > 0.5;
            if (on && start < 0) start = i;
            else if (!on && start >= 0) {
              const x0 = u.valToPos(xs[start], "x", true);
              const x1 = u.valToPos(xs[i - 1], "x", true);
              ctx.fillRect(x0, top, Math.max(1, x1 - x0), height);
              start = -1;
            }
          }
          ctx.restore();
        },
      ],
    },
  };
}

function makeOpts(title, yLabel, series, width, height, syncKey, getContact, onSelect) {
  return {
    title,
    width,
    height,
    pxAlign: 0,
    legend: { live: true },
    cursor: {
      sync: { key: syncKey },
      drag: { x: true, y: false, setScale: false },
    },
    scales: { x: { time: false } },
    axes: [
      { label: "loop time (s)", stroke: "#9aa7b4", grid: { stroke: "#2a3440" }, ticks: { stroke: "#2a3440" } },
      { label: yLabel, stroke: "#9aa7b4", grid: { stroke: "#2a3440" }, ticks: { stroke: "#2a3440" }, size: 60 },
    ],
    series: [
      { label: "t (s)", value: (u, v) => (v == null ? "–" : v.toFixed(3)) },
      ...series.map((s) => ({
        label: s.label,
        stroke: s.stroke,
        width: s.width,
        dash: s.dash,
        spanGaps: false,
        points: { show: false },
        value: (u, v) => (v == null || Number.isNaN(v) ? "–" : v.toFixed(3)),
      })),
    ],
    plugins: [contactShading(getContact)],
    hooks: {
      setSelect: [
        (u) => {
          if (u.select.width > 4) {
            const min = u.posToVal(u.select.left, "x");
            const max = u.posToVal(u.select.left + u.select.width, "x");
            onSelect(min, max);
          }
          u.setSelect({ left: 0, top: 0, width: 0, height: 0 }, false);
        },
      ],
    },
  };
}

export class LivePlots {
  /**
   * @param {{ring: ColumnRing, tempEl: HTMLElement, fluxEl: HTMLElement, onViewChange?: (v: any) => void}} opts
   */
  constructor({ ring, tempEl, fluxEl, onViewChange }) {
    this.ring = ring;
    this.mode = "live"; // live | paused | replay
    this.windowS = 20;
    this.lastDrawnTotal = -1;
    this.snapshot = null; // {cols, t0, t1} while paused or replaying
    this.viewEnd = 0; // paused: right edge of the view (s)
    this.zoom = null; // paused: {min, max} from a drag
    this.onViewChange = onViewChange || (() => {});
    this._contact = null;
    this.stats = { frames: 0, draws: 0, longFrames: 0, lastFrameMs: 0, maxDrawMs: 0, drawMsTotal: 0 };
    const w = Math.max(300, tempEl.clientWidth || 800);
    const getContact = () => this._contact;
    const onSelect = (min, max) => this.zoomTo(min, max);
    this.temp = new uPlot(
      makeOpts("Temperature: display vs robot", "°C", TEMP_SERIES, w, PLOT_HEIGHT, "tt", getContact, onSelect),
      this._empty(TEMP_SERIES),
      tempEl,
    );
    this.flux = new uPlot(
      makeOpts("Heat flux: master vs slave", "W", FLUX_SERIES, w, PLOT_HEIGHT, "tt", getContact, onSelect),
      this._empty(FLUX_SERIES),
      fluxEl,
    );
    for (const u of [this.temp, this.flux]) {
      u.over.addEventListener("dblclick", () => this.resetZoom());
    }
    // Live frames are drawn from at most ~2 points per pixel column (min/max per bucket).
    this.decimator = new Decimator(PLOT_COLUMNS, 2 * w);
    this._resize = () => {
      const width = Math.max(300, tempEl.clientWidth);
      this.temp.setSize({ width, height: PLOT_HEIGHT });
      this.flux.setSize({ width, height: PLOT_HEIGHT });
      this.decimator.resize(2 * width);
      this.lastDrawnTotal = -1;
    };
    window.addEventListener("resize", this._resize);
    this._frame = this._frame.bind(this);
    this._prevFrameAt = 0;
    this._lastDrawAt = 0;
    this._lastDrawMs = 0;
    requestAnimationFrame(this._frame);
  }

  _empty(series) {
    return [new Float64Array(0), ...series.map(() => new Float64Array(0))];
  }

  /** Hide the series whose column the stream (or a replay) does not carry. */
  _showPresent(present) {
    const key = [...present].sort().join(",");
    if (key === this._presentKey) return;
    this._presentKey = key;
    TEMP_SERIES.forEach((s, i) => this.temp.setSeries(i + 1, { show: present.has(s.key) }));
    FLUX_SERIES.forEach((s, i) => this.flux.setSeries(i + 1, { show: present.has(s.key) }));
  }

  _dataFrom(cols) {
    return {
      temp: [cols.t_s, ...TEMP_SERIES.map((s) => cols[s.key])],
      flux: [cols.t_s, ...FLUX_SERIES.map((s) => cols[s.key])],
    };
  }

  setWindow(seconds) {
    this.windowS = Math.min(60, Math.max(10, Number(seconds) || 20));
    this.lastDrawnTotal = -1;
    if (this.mode === "paused") this._drawPaused();
    this.onViewChange(this.view());
  }

  /** Freeze the view: copy the buffer once, then scroll and zoom in the copy. */
  pause() {
    if (this.mode !== "live") return;
    const all = this.ring.window(this.ring.length);
    const cols = {};
    for (const k of Object.keys(all)) cols[k] = all[k].slice();
    this.snapshot = { cols };
    this.mode = "paused";
    const t = cols.t_s;
    this.viewEnd = t.length ? t[t.length - 1] : 0;
    this.zoom = null;
    this._contact = cols.contact;
    const d = this._dataFrom(cols);
    this.temp.setData(d.temp, false);
    this.flux.setData(d.flux, false);
    this._drawPaused();
    this.onViewChange(this.view());
  }

  resume() {
    this.mode = "live";
    this.snapshot = null;
    this.zoom = null;
    this.lastDrawnTotal = -1;
    this._presentKey = null;
    this.onViewChange(this.view());
  }

  /** Show a stored trial's samples (columns as from the server's samples endpoint). */
  replay(cols, label) {
    const n = cols.t_s ? cols.t_s.length : 0;
    const norm = {};
    for (const k of PLOT_COLUMNS) {
      const src = cols[k];
      const a = new Float64Array(n).fill(NaN);
      if (src) for (let i = 0; i < n; i++) a[i] = src[i] === true ? 1 : src[i] === false ? 0 : src[i] == null ? NaN : src[i];
      norm[k] = a;
    }
    this._showPresent(new Set(Object.keys(cols).filter((k) => cols[k] && Array.prototype.some.call(cols[k], (v) => v != null && !Number.isNaN(v)))));
    this.snapshot = { cols: norm, label };
    this.mode = "replay";
    this.zoom = null;
    this._contact = norm.contact;
    const d = this._dataFrom(norm);
    this.temp.setData(d.temp, true);
    this.flux.setData(d.flux, true);
    this.onViewChange(this.view());
  }

  zoomTo(min, max) {
    if (!(max > min)) return;
    if (this.mode === "live") this.pause();
    this.zoom = { min, max };
    this._setX(min, max);
    this.onViewChange(this.view());
  }

  resetZoom() {
    this.zoom = null;
    if (this.mode === "paused") this._drawPaused();
    else if (this.mode === "replay") {
      const t = this.snapshot.cols.t_s;
      if (t.length) this._setX(t[0], t[t.length - 1]);
    }
    this.onViewChange(this.view());
  }

  /** Paused: move the view's right edge to `endS` (seconds of loop time). */
  scrollTo(endS) {
    if (this.mode !== "paused") return;
    this.viewEnd = endS;
    this.zoom = null;
    this._drawPaused();
    this.onViewChange(this.view());
  }

  /** What the scroll bar needs: buffer extent and current view. */
  view() {
    const src = this.mode === "live" ? null : this.snapshot?.cols.t_s;
    let t0 = NaN;
    let t1 = NaN;
    if (src && src.length) {
      t0 = src[0];
      t1 = src[src.length - 1];
    } else if (this.ring.length) {
      const all = this.ring.window(this.ring.length);
      t0 = all.t_s[0];
      t1 = all.t_s[all.t_s.length - 1];
    }
    return { mode: this.mode, windowS: this.windowS, t0, t1, viewEnd: this.viewEnd, zoom: this.zoom, label: this.snapshot?.label };
  }

  _setX(min, max) {
    this.temp.batch(() => this.temp.setScale("x", { min, max }));
    this.flux.batch(() => this.flux.setScale("x", { min, max }));
  }

  _drawPaused() {
    const t = this.snapshot?.cols.t_s;
    if (!t || !t.length) return;
    const end = Math.min(this.viewEnd, t[t.length - 1]);
    this._setX(Math.max(t[0], end - this.windowS), end);
  }

  _frame(now) {
    const s = this.stats;
    if (this._prevFrameAt) {
      const dt = now - this._prevFrameAt;
      s.lastFrameMs = dt;
      if (dt > 50) s.longFrames += 1;
    }
    this._prevFrameAt = now;
    s.frames += 1;
    // Drawing may take at most about a quarter of the main thread, which also parses the
    // stream and answers the experimenter: at most 30 frames/s (thermal signals change over
    // 0.1-10 s), and on a slow or loaded machine less often rather than fall behind.
    const due = now - this._lastDrawAt >= Math.min(500, Math.max(MIN_FRAME_MS, 3 * this._lastDrawMs));
    if (this.mode === "live" && this.ring.total !== this.lastDrawnTotal && due) {
      const t0 = performance.now();
      this.lastDrawnTotal = this.ring.total;
      this._showPresent(this.ring.seen);
      const all = this.ring.window(this.ring.length);
      const t = all.t_s;
      const tEnd = t.length ? t[t.length - 1] : 0;
      const start = ColumnRing.lowerBound(t, tEnd - this.windowS);
      const raw = {};
      for (const k of PLOT_COLUMNS) raw[k] = all[k].subarray(start);
      const cols = this.decimator.run(raw);
      this._contact = cols.contact;
      const d = this._dataFrom(cols);
      // batch(): draw now, inside this frame, so the measured time is the real cost.
      this.temp.batch(() => this.temp.setData(d.temp, true));
      this.flux.batch(() => this.flux.setData(d.flux, true));
      const ms = performance.now() - t0;
      this._lastDrawAt = now;
      this._lastDrawMs = ms;
      s.draws += 1;
      s.drawMsTotal += ms;
      s.maxDrawMs = Math.max(s.maxDrawMs, ms);
    }
    requestAnimationFrame(this._frame);
  }
}
