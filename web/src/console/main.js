/**
 * The experimenter's console: wiring of the live plots, the e-stop, health and the panels.
 *
 * Talks to the server only through docs/api.md (lib/endpoints.js). The e-stop is a fixed
 * button in the top bar and the Esc key anywhere on the page; it is sent even when the rest of
 * the page is busy, and retried once on a network error.
 */
import "uplot/dist/uPlot.min.css";
import "./console.css";
import { api, get, post } from "../lib/api.js";
import { $, $$, fmt, toast } from "../lib/dom.js";
import { EP } from "../lib/endpoints.js";
import { LivePlots, PLOT_COLUMNS } from "../lib/liveplot.js";
import { ColumnRing } from "../lib/ring.js";
import { Telemetry } from "../lib/telemetry.js";
import { initControls } from "./control.js";
import { initIdentification } from "./identify.js";
import { renderHealth } from "./health.js";
import { initReport } from "./report.js";
import { initSession } from "./session.js";
import { initTuning } from "./tuning.js";

/** Seconds of history kept for scrolling back (at the loop's rate; fixed memory). */
const BUFFER_S = 120;
/** The newest GET /api/health answer. */
const state = { health: null };

window.addEventListener("teletherm:unauthorized", () => {
  location.href = `/login?next=${encodeURIComponent(location.pathname + location.search)}`;
});

// ---- tabs -------------------------------------------------------------------------------
function selectTab(name) {
  for (const b of $$(".tabs button")) b.setAttribute("aria-selected", String(b.dataset.tab === name));
  for (const p of $$(".tabpanel")) p.hidden = p.dataset.panel !== name;
  document.dispatchEvent(new CustomEvent("teletherm:tab", { detail: name }));
}
for (const b of $$(".tabs button")) b.addEventListener("click", () => selectTab(b.dataset.tab));

// ---- e-stop -----------------------------------------------------------------------------
async function estop(source) {
  const btn = $("#estop");
  btn.classList.add("engaged");
  for (let attempt = 0; attempt < 2; attempt++) {
    try {
      await post(EP.estop, { reason: `console ${source}` });
      toast("E-STOP sent: drive off on both sides");
      pollHealth();
      return;
    } catch (err) {
      if (err.status !== 0 || attempt === 1) {
        toast(`E-STOP FAILED: ${err.message}`, 8000);
        return;
      }
    }
  }
}
$("#estop").addEventListener("click", () => estop("button"));
// Esc anywhere (capture phase, so no widget can swallow it).
window.addEventListener(
  "keydown",
  (ev) => {
    if (ev.key === "Escape" && !ev.repeat) {
      ev.preventDefault();
      estop("key Esc");
    }
  },
  true,
);
window.teletherm = { estop };

// ---- health -----------------------------------------------------------------------------
async function pollHealth() {
  try {
    const h = await get(EP.health);
    state.health = h;
    renderHealth(h);
    document.body.dataset.mode = h?.mode ?? "";
    // the virtual object: the simulator's robot finger, all-simulated or on a real display
    $("#sim-card").hidden = h?.mode && h.mode !== "sim" && h.mode !== "hybrid";
  } catch (err) {
    $("#loop-badge").textContent = `server unreachable`;
    $("#loop-badge").className = "badge bad";
  }
}

// ---- plots ------------------------------------------------------------------------------
const RING_COLUMNS = [...PLOT_COLUMNS, "i_master_a", "i_slave_a"];
const ring = new ColumnRing(RING_COLUMNS, BUFFER_S * 1000);
const plots = new LivePlots({
  ring,
  tempEl: $("#plot-temp"),
  fluxEl: $("#plot-flux"),
  onViewChange: renderView,
});
const telemetry = new Telemetry({
  ring,
  onStatus: (s) => {
    const b = $("#stream-badge");
    b.textContent = `stream ${s}`;
    b.className = `badge ${s === "live" ? "ok" : s === "connecting" ? "warn" : "bad"}`;
    if (s === "unauthorized") window.dispatchEvent(new CustomEvent("teletherm:unauthorized"));
  },
  onEvent: (ev) => document.dispatchEvent(new CustomEvent("teletherm:event", { detail: ev })),
});

function renderView(v) {
  $("#pause-btn").textContent = v.mode === "live" ? "Pause" : "Live";
  const scroll = $("#scroll");
  scroll.disabled = v.mode !== "paused";
  if (v.mode === "paused" && Number.isFinite(v.t0) && v.t1 > v.t0) {
    scroll.value = String(Math.round(((v.viewEnd - v.t0) / (v.t1 - v.t0)) * 1000));
  } else if (v.mode === "live") scroll.value = "1000";
  const info = $("#view-info");
  if (v.mode === "live") info.textContent = `live, last ${v.windowS} s`;
  else if (v.zoom) info.textContent = `${v.mode}: zoom ${fmt(v.zoom.min, 2)}–${fmt(v.zoom.max, 2)} s`;
  else if (v.mode === "paused") info.textContent = `paused at ${fmt(v.viewEnd, 2)} s (buffer ${fmt(v.t0, 1)}–${fmt(v.t1, 1)} s)`;
  else info.textContent = "replay";
  $("#replay-banner").hidden = v.mode !== "replay";
  if (v.mode === "replay") $("#replay-label").textContent = `Replaying ${v.label ?? "a stored trial"}`;
}

// URL options: ?stream=100 (decimated stream, e.g. on a tablet), ?window=60 (seconds).
const urlOpts = new URLSearchParams(location.search);
if (urlOpts.has("stream")) $("#stream-rate").value = urlOpts.get("stream");
if (urlOpts.has("window")) $("#window-s").value = urlOpts.get("window");
telemetry.rateHz = $("#stream-rate").value ? Number($("#stream-rate").value) : null;
plots.setWindow(Number($("#window-s").value));

$("#window-s").addEventListener("change", (e) => plots.setWindow(Number(e.target.value)));
$("#stream-rate").addEventListener("change", (e) => telemetry.setRate(e.target.value ? Number(e.target.value) : null));
$("#pause-btn").addEventListener("click", () => (plots.mode === "live" ? plots.pause() : plots.resume()));
$("#zoom-reset").addEventListener("click", () => plots.resetZoom());
$("#replay-exit").addEventListener("click", () => plots.resume());
$("#scroll").addEventListener("input", (e) => {
  const v = plots.view();
  if (!Number.isFinite(v.t0)) return;
  const end = v.t0 + (Number(e.target.value) / 1000) * (v.t1 - v.t0);
  plots.scrollTo(Math.max(end, v.t0 + Math.min(v.windowS, v.t1 - v.t0)));
});

// Numeric readouts of the newest sample, 4 times a second.
setInterval(() => {
  const r = $("#readouts");
  const parts = [
    ["T display", ring.last("T_display_c"), "°C"],
    ["T robot", ring.last("T_robot_c"), "°C"],
    ["φ master", ring.last("phi_master_w"), "W"],
    ["φ slave", ring.last("phi_slave_w"), "W"],
    ["I master", ring.last("i_master_a"), "A"],
    ["I slave", ring.last("i_slave_a"), "A"],
    ["contact", ring.last("contact") > 0.5 ? "yes" : "no", ""],
    ["rx", telemetry.rateEstimate, "samples/s"],
  ];
  r.replaceChildren(
    ...parts.map(([k, v, u]) => {
      const s = document.createElement("span");
      s.append(`${k} `);
      const b = document.createElement("b");
      b.textContent = typeof v === "number" ? fmt(v, 2) : v;
      s.append(b, ` ${u}`);
      return s;
    }),
  );
  const st = plots.stats;
  const mem = performance.memory ? ` · heap ${(performance.memory.usedJSHeapSize / 1e6).toFixed(1)} MB` : "";
  $("#plot-health").textContent =
    `plots: ${st.draws} draws / ${st.frames} frames, ${st.longFrames} long frames, ` +
    `max draw ${st.maxDrawMs.toFixed(1)} ms · buffer ${ring.length} samples · server dropped ${telemetry.droppedByServer}${mem}`;
}, 250);

// Test and debugging hook: read-only figures of the live view.
window.teletherm.stats = () => ({
  ringTotal: ring.total,
  ringLength: ring.length,
  frames: telemetry.frames,
  samples: telemetry.samples,
  rxRate: telemetry.rateEstimate,
  droppedByServer: telemetry.droppedByServer,
  plot: { ...plots.stats },
  view: plots.view(),
  lastT: ring.last("t_s"),
  xMin: plots.temp.scales.x.min,
  xMax: plots.temp.scales.x.max,
  heapBytes: performance.memory ? performance.memory.usedJSHeapSize : null,
});

/** The newest `n` samples of some columns, as plain arrays (tests, debugging). */
window.teletherm.ringWindow = (columns, n) => {
  const w = ring.window(n);
  return Object.fromEntries(columns.map((c) => [c, Array.from(w[c] ?? [])]));
};

// ---- start ------------------------------------------------------------------------------
async function start() {
  try {
    await api("GET", EP.control); // also proves the login cookie works (401 -> /login)
  } catch (err) {
    if (err.status === 401) return;
  }
  telemetry.start();
  pollHealth();
  setInterval(pollHealth, 500);
  initControls({ plots });
  initSession();
  initIdentification();
  initReport({ plots });
  initTuning({ ring, getHealth: () => state.health });
}
start();
