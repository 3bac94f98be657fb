/**
 * The tuning card: a gains proposal from `teletherm autotune` (docs/bringup.md part 2) shown,
 * applied, and checked on the rig.
 *
 * The experimenter opens the proposal file (read in the browser, never uploaded), picks a
 * scheme and sees each loop's gains, method and stated margins, and the predicted step response
 * of its display loop. "Apply" sends the proposal's own body to PUT /api/control/coupling (the
 * server validates every gain; a 422 is shown as is). "Step test" then measures the display
 * loop on the rig: it moves the neutral setpoint by 1 C (down when that would pass 35 C) with
 * PUT /api/control/neutral, records the display temperature from the telemetry for the
 * prediction's duration, puts the setpoint back, and plots the measured response beside the
 * predicted one — the same linear loop driven by the station's 1 C/s neutral ramp.
 *
 * Safety: the test only moves the neutral setpoint inside the server's 29-35 C range; it does
 * not start unless the station is safe, runs this scheme with these gains and the robot finger
 * is free, and it stops (setpoint restored) on a touch, a trip or an e-stop.
 */
import uPlot from "uplot";
import { api, get } from "../lib/api.js";
import { $, el, fmt, showAnswer } from "../lib/dom.js";
import { EP } from "../lib/endpoints.js";
import { parseProposal, rampResponse, responseFigures, rmsDifference } from "./tuning_math.js";

/** The station's neutral setpoint ramp (docs/api.md, PUT /api/control/neutral), C/s. */
const NEUTRAL_RAMP_C_PER_S = 1.0;
const NEUTRAL_MAX_C = 35.0;
const DISPLAY_LOOP = "master_temp";
const AXIS = { stroke: "#9aa7b4", grid: { stroke: "#2a3440" }, ticks: { stroke: "#2a3440" } };

let proposal = null;
let chart = null;
let running = false;

function entry() {
  return proposal?.schemes?.[$("#tune-scheme").value] ?? null;
}

function renderScheme(health) {
  const e = entry();
  const rows = [el("tr", {}, ...["loop", "kp", "ki", "method", "gain margin", "phase margin"].map((h) => el("th", {}, h)))];
  for (const [loop, g] of Object.entries(e?.gains ?? {})) {
    const m = e.margins?.[loop] ?? {};
    rows.push(
      el(
        "tr",
        { "data-loop": loop },
        el("td", {}, loop),
        el("td", {}, fmt(g.kp, 4)),
        el("td", {}, fmt(g.ki, 4)),
        el("td", {}, e.method?.[loop] ?? "–"),
        el("td", {}, fmt(m.gain_margin, 2)),
        el("td", {}, m.phase_margin_deg == null ? "–" : `${fmt(m.phase_margin_deg, 0)}°`),
      ),
    );
  }
  $("#tune-loops").replaceChildren(...rows);
  const rate = health?.loop?.rate_hz;
  const notes = [`${proposal.method ?? "relay"} proposal${proposal.station ? ` for ${proposal.station}` : ""}, at ${fmt(proposal.rate_hz, 0)} Hz`];
  if (rate && proposal.rate_hz && Math.abs(rate - proposal.rate_hz) > 1e-6) {
    notes.push(`— this station's loop runs at ${fmt(rate, 0)} Hz: the gains were designed for another rate`);
  }
  $("#tune-info").textContent = notes.join(" ");
  $("#tune-apply").disabled = !e;
  const pred = e?.predicted_step?.[DISPLAY_LOOP];
  $("#tune-step").disabled = !e || !pred;
  $("#tune-step").title = pred ? "" : "this proposal predicts no display-loop step (relay proposals)";
  draw(pred ? predicted(pred, 1.0) : null, null);
  $("#tune-result").textContent = pred
    ? `predicted (${pred.load}): overshoot ${fmt(100 * pred.overshoot, 0)} %, settles in ${fmt(pred.settling_s, 1)} s`
    : "";
}

/** The predicted response to a neutral change of `stepC`, normalised (0 -> 1). */
function predicted(pred, stepC) {
  const y = pred.y.map((v) => v / pred.step);
  return { t: pred.t_s, y: rampResponse(pred.t_s, y, Math.abs(stepC) / NEUTRAL_RAMP_C_PER_S) };
}

function draw(pred, meas) {
  const box = $("#tune-plot");
  if (chart) chart.destroy();
  chart = null;
  if (!pred) return;
  const xs = [...new Set([...pred.t, ...(meas?.t ?? [])])].sort((a, b) => a - b);
  const at = (src) => {
    const m = new Map(src.t.map((t, i) => [t, src.y[i]]));
    return xs.map((x) => (m.has(x) ? m.get(x) : null));
  };
  const series = [{}, { label: "predicted", stroke: "#3db5ff", width: 2, spanGaps: true, points: { show: false } }];
  const data = [xs, at(pred)];
  if (meas) {
    series.push({ label: "measured", stroke: "#ff8a3d", spanGaps: true, points: { show: false } });
    data.push(at(meas));
  }
  chart = new uPlot(
    {
      width: Math.max(260, box.clientWidth || 320),
      height: 170,
      scales: { x: { time: false } },
      axes: [{ ...AXIS, label: "s after the setpoint change" }, { ...AXIS, label: "fraction of the step" }],
      series,
    },
    data,
    box,
  );
}

function sameGains(a, b) {
  const close = (x, y) => Math.abs(x - y) <= 1e-9 * Math.max(1, Math.abs(x), Math.abs(y));
  return Object.entries(b ?? {}).every(([loop, g]) => a?.[loop] && close(a[loop].kp, g.kp) && close(a[loop].ki, g.ki));
}

async function apply() {
  const e = entry();
  try {
    await api("PUT", EP.coupling, e.apply.body);
    showAnswer($("#tune-answer"), `applied: ${e.apply.body.coupling} with the proposal's gains`);
    document.dispatchEvent(new CustomEvent("teletherm:control-changed"));
  } catch (err) {
    showAnswer($("#tune-answer"), err);
  }
}

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

async function stepTest(ring, getHealth) {
  if (running) return;
  const e = entry();
  const pred = e.predicted_step[DISPLAY_LOOP];
  const answer = $("#tune-answer");
  let c;
  try {
    c = await get(EP.control);
  } catch (err) {
    showAnswer(answer, err);
    return;
  }
  const scheme = e.apply.body.coupling;
  const refuse = (why) => showAnswer(answer, new Error(`step test not started: ${why}`));
  if (c.coupling !== scheme || !sameGains(c.gains, e.apply.body.gains)) {
    return refuse(`the station runs ${c.coupling} with other gains: apply this proposal first`);
  }
  if (c.safety?.state !== "ok" || c.safety?.estop) return refuse(`safety is ${c.safety?.state}${c.safety?.estop ? " (e-stop)" : ""}: reset first`);
  if (ring.last("contact") > 0.5) return refuse("the robot finger is touching (the coupling law runs, not the neutral hold)");
  const n0 = c.neutral_c;
  const target = n0 + 1 <= NEUTRAL_MAX_C ? n0 + 1 : n0 - 1;
  const stepC = target - n0;
  const durS = pred.t_s[pred.t_s.length - 1];
  running = true;
  $("#tune-step").disabled = true;
  let aborted = "";
  let y0 = NaN;
  let tStart = NaN;
  try {
    // A step from rest: the display held at the neutral setpoint, still, for a second (after
    // a release or a new coupling it ramps back at 1 C/s first), at most SETTLE_WAIT_S.
    const waitEnd = ring.last("t_s") + SETTLE_WAIT_S;
    for (;;) {
      const rest = atRest(ring, n0);
      if (rest.ok) {
        y0 = rest.mean;
        break;
      }
      if (!(ring.last("t_s") < waitEnd)) {
        throw new Error(`the display did not settle at the neutral ${fmt(n0, 1)} °C (${rest.why})`);
      }
      showAnswer(answer, `step test: waiting for the display to settle at ${fmt(n0, 1)} °C (${rest.why})…`);
      await sleep(250);
      if (ring.last("contact") > 0.5) throw new Error("the robot finger touched something");
    }
    tStart = ring.last("t_s");
    await api("PUT", EP.neutral, { neutral_c: target });
    showAnswer(answer, `step test: neutral ${fmt(n0, 1)} → ${fmt(target, 1)} °C for ${fmt(durS, 0)} s…`);
    while (ring.last("t_s") < tStart + durS) {
      await sleep(200);
      const h = getHealth();
      if (ring.last("contact") > 0.5) aborted = "the robot finger touched something";
      else if (h && (h.safety?.state !== "ok" || h.safety?.estop)) aborted = `safety ${h.safety?.state}${h.safety?.estop ? " (e-stop)" : ""}`;
      if (aborted) break;
    }
  } catch (err) {
    aborted = err.message;
  } finally {
    try {
      await api("PUT", EP.neutral, { neutral_c: n0 });
    } catch (err) {
      aborted = `${aborted ? `${aborted}; ` : ""}could not restore the neutral setpoint ${n0} °C: ${err.message}`;
    }
    running = false;
    $("#tune-step").disabled = false;
  }
  if (aborted) {
    showAnswer(answer, new Error(`step test stopped: ${aborted}; neutral setpoint back to ${fmt(n0, 1)} °C`));
    return;
  }
  const w = ring.window(ring.length);
  const t = [];
  const y = [];
  for (let i = 0; i < w.t_s.length; i++) {
    const dt = w.t_s[i] - tStart;
    if (dt >= 0 && dt <= durS && Number.isFinite(w.T_display_c[i])) {
      // decimate to ~100 Hz for the plot, whatever the stream's rate
      if (t.length && dt - t[t.length - 1] < 0.01) continue;
      t.push(Number(dt.toFixed(3)));
      y.push((w.T_display_c[i] - y0) / stepC);
    }
  }
  const p = predicted(pred, stepC);
  draw(p, { t, y });
  const fm = responseFigures(t, y);
  const fp = responseFigures(p.t, p.y);
  const rms = rmsDifference(t, y, p.t, p.y);
  const res = $("#tune-result");
  res.dataset.rms = String(rms);
  res.dataset.final = String(mean(y.slice(-Math.max(1, Math.floor(y.length / 10)))));
  res.dataset.samples = String(t.length);
  res.dataset.startC = String(y0);
  res.textContent =
    `measured: overshoot ${fmt(100 * fm.overshoot, 0)} %, settles in ${fmt(fm.settling_s, 1)} s · ` +
    `predicted (${pred.load}, 1 °C/s ramp): ${fmt(100 * fp.overshoot, 0)} %, ${fmt(fp.settling_s, 1)} s · ` +
    `rms difference ${fmt(rms, 3)} of the step`;
  showAnswer(answer, `step test done: neutral back to ${fmt(n0, 1)} °C`);
}

/** Seconds of loop time the test waits for the display to come to rest at neutral. */
const SETTLE_WAIT_S = 30;

/** Is the display at rest at `neutralC`: its last second within 0.15 C of it, spread < 0.1 C? */
function atRest(ring, neutralC) {
  const n = ring.length;
  if (n < 2) return { ok: false, why: "no telemetry" };
  const w = ring.window(n);
  const tEnd = w.t_s[n - 1];
  let lo = Infinity;
  let hi = -Infinity;
  let sum = 0;
  let count = 0;
  for (let i = n - 1; i >= 0 && w.t_s[i] >= tEnd - 1.0; i--) {
    const v = w.T_display_c[i];
    if (!Number.isFinite(v)) continue;
    lo = Math.min(lo, v);
    hi = Math.max(hi, v);
    sum += v;
    count++;
  }
  if (count < 10 || !(w.t_s[0] <= tEnd - 1.0)) return { ok: false, why: "less than 1 s of telemetry" };
  const m = sum / count;
  if (Math.abs(m - neutralC) > 0.15) return { ok: false, why: `display at ${fmt(m, 2)} °C` };
  if (hi - lo > 0.1) return { ok: false, why: `display moving, ${fmt(hi - lo, 2)} K in 1 s` };
  return { ok: true, mean: m };
}

function mean(a) {
  let s = 0;
  let n = 0;
  for (const v of a) {
    if (Number.isFinite(v)) {
      s += v;
      n++;
    }
  }
  return n ? s / n : NaN;
}

/** Wire the card; `ring` is the live telemetry ring, `getHealth()` the newest /api/health. */
export function initTuning({ ring, getHealth }) {
  $("#tune-file").addEventListener("change", async (ev) => {
    const file = ev.target.files?.[0];
    if (!file) return;
    try {
      proposal = parseProposal(await file.text());
    } catch (err) {
      proposal = null;
      $("#tune-scheme").replaceChildren();
      $("#tune-loops").replaceChildren();
      $("#tune-apply").disabled = $("#tune-step").disabled = true;
      draw(null, null);
      showAnswer($("#tune-answer"), new Error(`${file.name}: ${err.message}`));
      return;
    }
    let current = null;
    try {
      current = (await get(EP.control)).coupling;
    } catch {
      /* shown by the other cards */
    }
    const names = Object.keys(proposal.schemes);
    $("#tune-scheme").replaceChildren(...names.map((s) => el("option", { value: s, selected: s === current }, s)));
    showAnswer($("#tune-answer"), `${file.name}: ${names.length} schemes`);
    renderScheme(getHealth());
  });
  $("#tune-scheme").addEventListener("change", () => renderScheme(getHealth()));
  $("#tune-apply").addEventListener("click", apply);
  $("#tune-step").addEventListener("click", () => stepTest(ring, getHealth));
}
