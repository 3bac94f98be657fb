/**
 * The session report: percent correct, the confusion matrix as a heat map, the psychometric
 * function with the server's fit, the staircase tracks, per-trial transparency, replay of a
 * stored trial's samples on the live plots, and the export links.
 *
 * Tallies (percent correct, confusion counts, points of the psychometric function, staircase
 * tracks) are drawn from the stored trials as the server lists them; the fitted curve and the
 * thresholds come from the server's analysis (GET /api/sessions/{id}/report) — the browser does
 * no statistics of its own.
 */
import uPlot from "uplot";
import { get } from "../lib/api.js";
import { $, el, fmt, showAnswer } from "../lib/dom.js";
import { EP } from "../lib/endpoints.js";
import { machineConfusion } from "./machine.js";
import { loadSessionsInto, stimulusText } from "./session.js";

const charts = { psy: null, stair: null };
const DARK_AXIS = { stroke: "#9aa7b4", grid: { stroke: "#2a3440" }, ticks: { stroke: "#2a3440" } };

function answered(trials) {
  return trials.filter((t) => t.response);
}

/** Confusion counts: rows = correct answer (what was presented), columns = the answer given. */
export function confusion(trials) {
  const rows = [];
  const cols = [];
  const counts = new Map();
  for (const t of answered(trials)) {
    const truth = t.correct_answer ?? stimulusText(t.stimulus);
    const given = t.response.answer;
    if (truth == null || given == null) continue;
    if (!rows.includes(truth)) rows.push(truth);
    if (!cols.includes(given)) cols.push(given);
    const k = `${truth}\u0000${given}`;
    counts.set(k, (counts.get(k) ?? 0) + 1);
  }
  const labels = [...new Set([...rows, ...cols])].sort();
  const matrix = labels.map((r) => labels.map((c) => counts.get(`${r}\u0000${c}`) ?? 0));
  return { labels, matrix };
}

export function drawConfusion(canvas, { labels, matrix }) {
  const ctx = canvas.getContext("2d");
  const W = canvas.width;
  const H = canvas.height;
  ctx.clearRect(0, 0, W, H);
  ctx.fillStyle = "#9aa7b4";
  ctx.font = "12px system-ui, sans-serif";
  const n = labels.length;
  if (!n) {
    ctx.fillText("no answered trials yet", 10, 20);
    return;
  }
  const left = 90;
  const top = 40;
  const cell = Math.min((W - left - 10) / n, (H - top - 10) / n);
  ctx.save();
  ctx.fillText("answer →", left, 12);
  ctx.translate(10, top + (cell * n) / 2);
  ctx.rotate(-Math.PI / 2);
  ctx.fillText("presented →", -30, 0);
  ctx.restore();
  for (let r = 0; r < n; r++) {
    const total = matrix[r].reduce((a, b) => a + b, 0) || 1;
    for (let c = 0; c < n; c++) {
      const p = matrix[r][c] / total; // row-normalised: P(answer | presented)
      const x = left + c * cell;
      const y = top + r * cell;
      ctx.fillStyle = `rgba(61, 181, 255, ${0.08 + 0.92 * p})`;
      ctx.fillRect(x, y, cell - 2, cell - 2);
      ctx.fillStyle = p > 0.5 ? "#0d1116" : "#e4e9ee";
      ctx.fillText(String(matrix[r][c]), x + cell / 2 - 4, y + cell / 2 + 4);
    }
    ctx.fillStyle = "#9aa7b4";
    ctx.fillText(String(labels[r]).slice(0, 12), 16, top + r * cell + cell / 2 + 4);
  }
  for (let c = 0; c < n; c++) {
    ctx.save();
    ctx.translate(left + c * cell + cell / 2, top - 4);
    ctx.rotate(-Math.PI / 6);
    ctx.fillText(String(labels[c]).slice(0, 10), 0, 0);
    ctx.restore();
  }
}

/** Proportion correct per intensity (the psychometric function's points). */
export function psychometricPoints(trials) {
  const by = new Map();
  for (const t of answered(trials)) {
    if (t.intensity == null || t.response.correct == null) continue;
    const e = by.get(t.intensity) ?? { n: 0, k: 0 };
    e.n += 1;
    e.k += t.response.correct ? 1 : 0;
    by.set(t.intensity, e);
  }
  const xs = [...by.keys()].sort((a, b) => a - b);
  return { x: xs, p: xs.map((x) => by.get(x).k / by.get(x).n), n: xs.map((x) => by.get(x).n) };
}

function chartWidth(el_) {
  return Math.max(280, el_.clientWidth || 380);
}

/** Standard normal CDF (Abramowitz & Stegun 7.1.26 erf, |error| < 1.5e-7). */
function ndtr(z) {
  const x = Math.abs(z) / Math.SQRT2;
  const t = 1 / (1 + 0.3275911 * x);
  const y = 1 - ((((1.061405429 * t - 1.453152027) * t + 1.421413741) * t - 0.284496736) * t + 0.254829592) * t * Math.exp(-x * x);
  return z >= 0 ? 0.5 * (1 + y) : 0.5 * (1 - y);
}

/**
 * The fitted psychometric function the server reports (server/experiments/analysis.py `psi`):
 * psi(x) = guess + (1 - guess - lapse) F(x; alpha, beta), F logistic, normal or Weibull.
 * Evaluated here only to draw it.
 */
export function psi(fit, x) {
  const { family, alpha, beta } = fit;
  let f;
  if (family === "logistic") f = 1 / (1 + Math.exp(-(x - alpha) / beta));
  else if (family === "normal") f = ndtr((x - alpha) / beta);
  else f = 1 - Math.exp(-((Math.max(0, x) / alpha) ** beta));
  return fit.guess + (1 - fit.guess - fit.lapse) * f;
}

function drawPsychometric(container, points, fit) {
  const hasFit = fit && Number.isFinite(fit.alpha) && Number.isFinite(fit.beta);
  const lo = points.x.length ? Math.min(...points.x) : 0;
  const hi = points.x.length ? Math.max(...points.x) : 1;
  // Effusivity levels span decades: a log axis when they do (and the curve spaced to match).
  const logX = lo > 0 && hi / lo >= 10;
  const at = (i) => (logX ? lo * (hi / lo) ** (i / 60) : lo + ((hi - lo) * i) / 60);
  const curveX = hasFit ? Array.from({ length: 61 }, (_, i) => at(i)) : [];
  const xs = [...new Set([...points.x, ...curveX])].sort((a, b) => a - b);
  const px = xs.map((x) => {
    const i = points.x.indexOf(x);
    return i >= 0 ? points.p[i] : null;
  });
  const cy = xs.map((x) => (hasFit && curveX.includes(x) ? psi(fit, x) : null));
  if (charts.psy) charts.psy.destroy();
  charts.psy = new uPlot(
    {
      width: chartWidth(container),
      height: 200,
      scales: { x: logX ? { time: false, distr: 3, log: 10 } : { time: false }, y: { range: [0, 1] } },
      axes: [{ ...DARK_AXIS, label: logX ? "intensity (log)" : "intensity" }, { ...DARK_AXIS, label: "P(correct)" }],
      series: [
        {},
        { label: "observed", stroke: "#ff8a3d", paths: () => null, points: { show: true, size: 8, fill: "#ff8a3d" } },
        { label: "fit", stroke: "#3db5ff", width: 2, spanGaps: true, points: { show: false } },
      ],
    },
    [xs, px, cy],
    container,
  );
}

/**
 * Each staircase's intensity, trial by trial: from the server's adaptive summary
 * (report.adaptive[].handlers[name].intensities) when there is one, else from the trials.
 */
export function staircaseTracks(trials, adaptive) {
  const handlers = [];
  for (const block of adaptive ?? []) {
    for (const [name, h] of Object.entries(block.handlers ?? {})) {
      handlers.push({ name: adaptive.length > 1 ? `${block.block}/${name}` : name, values: h.intensities ?? [], threshold: h.threshold });
    }
  }
  if (handlers.length) {
    const len = Math.max(...handlers.map((h) => h.values.length));
    const x = Array.from({ length: len }, (_, i) => i + 1);
    return {
      names: handlers.map((h) => h.name),
      x,
      series: handlers.map((h) => x.map((_, i) => h.values[i] ?? null)),
      thresholds: handlers.map((h) => h.threshold),
    };
  }
  const ordered = trials.filter((t) => t.staircase && t.intensity != null).sort((a, b) => a.index - b.index);
  const names = [...new Set(ordered.map((t) => t.staircase))];
  const x = ordered.map((t) => t.index + 1);
  const series = names.map((n) => ordered.map((t) => (t.staircase === n ? t.intensity : null)));
  return { names, x, series, thresholds: [] };
}

const STAIR_COLOURS = ["#ff8a3d", "#3db5ff", "#7bd88f", "#c98cff"];

function drawStaircase(container, tracks) {
  if (charts.stair) charts.stair.destroy();
  charts.stair = new uPlot(
    {
      width: chartWidth(container),
      height: 200,
      scales: { x: { time: false } },
      axes: [{ ...DARK_AXIS, label: "trial" }, { ...DARK_AXIS, label: "intensity" }],
      series: [
        {},
        ...tracks.names.map((n, i) => ({
          label: n,
          stroke: STAIR_COLOURS[i % STAIR_COLOURS.length],
          width: 2,
          spanGaps: true,
          points: { show: true, size: 5 },
        })),
      ],
    },
    [tracks.x, ...tracks.series],
    container,
  );
}

const METRIC_KEYS = ["rms_temperature_error_c", "max_temperature_error_c", "rms_flux_error_w", "lag_s", "settling_s", "stable"];

function renderTrialTable(trials, plots) {
  const table = $("#report-trials");
  table.querySelector("thead").replaceChildren(
    el("tr", {}, ...["#", "stimulus", "answer", "ok", "RT s", ...METRIC_KEYS.map((k) => k.replace(/_/g, " ")), "clipped", ""].map((h) => el("th", {}, h))),
  );
  table.querySelector("tbody").replaceChildren(
    ...trials.map((t) => {
      const m = t.metrics ?? {};
      const r = t.response;
      const clipped = Boolean(m.limited_events);
      return el(
        "tr",
        { dataset: { trial: t.id }, class: clipped ? "clipped" : "" },
        el("td", {}, t.index + 1),
        el("td", {}, stimulusText(t.stimulus)),
        el("td", {}, r?.answer ?? "–"),
        el("td", {}, r?.correct == null ? "–" : r.correct ? "✓" : "✗"),
        el("td", {}, fmt(r?.reaction_time_s, 2)),
        ...METRIC_KEYS.map((k) => el("td", {}, typeof m[k] === "boolean" ? (m[k] ? "yes" : "NO") : fmt(m[k], 3))),
        el("td", { "data-testid": clipped ? "clipped" : "" }, clipped ? `${fmt(m.limited_s, 2)} s (${m.limited_events}×)` : "–"),
        el("td", {}, el("button", { type: "button", class: "replay", onclick: () => replay(t, plots) }, "replay")),
      );
    }),
  );
}

/** Parse the samples CSV (header of column names, then numbers) into columns. */
export function parseSamplesCsv(text) {
  const lines = text.split(/\r?\n/).filter((l) => l.length);
  if (!lines.length) return {};
  const names = lines[0].split(",");
  const cols = Object.fromEntries(names.map((n) => [n, new Float64Array(lines.length - 1)]));
  for (let r = 1; r < lines.length; r++) {
    const parts = lines[r].split(",");
    for (let c = 0; c < names.length; c++) {
      const v = parts[c];
      cols[names[c]][r - 1] = v === "True" || v === "true" ? 1 : v === "False" || v === "false" ? 0 : v === "" ? NaN : Number(v);
    }
  }
  return cols;
}

/** Fetch a trial's stored samples and show them on the plots. */
async function replay(trial, plots) {
  try {
    const res = await fetch(EP.trialSamples(trial.id), { credentials: "same-origin" });
    if (!res.ok) throw new Error(`${res.status} ${(await res.text()).slice(0, 200)}`);
    const cols = parseSamplesCsv(await res.text());
    if (!cols.t_s || !cols.t_s.length) throw new Error("this trial has no recorded samples");
    plots.replay(cols, `trial ${trial.index + 1} (${stimulusText(trial.stimulus)})`);
    window.scrollTo({ top: 0 });
  } catch (err) {
    showAnswer($("#report-answer"), err);
  }
}

function firstNumber(obj) {
  if (obj == null) return undefined;
  if (typeof obj === "number") return obj;
  const v = Object.values(obj).find((x) => typeof x === "number");
  return v;
}

function renderSummary(trials, a) {
  const ans = answered(trials);
  const scored = ans.filter((t) => t.response.correct != null && !t.practice);
  const pc = scored.length ? (100 * scored.filter((t) => t.response.correct).length) / scored.length : NaN;
  a = a ?? {};
  const threshold = a.psychometric_fit?.threshold ?? (a.adaptive ?? []).flatMap((b) => Object.values(b.handlers ?? {}).map((h) => h.threshold)).find((v) => v != null);
  const items = [
    ["percent correct", Number.isFinite(pc) ? `${pc.toFixed(1)} %` : "–"],
    ["answered", `${ans.length} / ${trials.length}`],
    ["d′", fmt(firstNumber(a.dprime), 2)],
    ["threshold", fmt(threshold, 3)],
    ["median RT", `${fmt(median(ans.map((t) => t.response.reaction_time_s).filter((v) => v != null)), 2)} s`],
    ["session", a.state ?? ""],
    ["clipped trials", String((a.limited_trials ?? []).length)],
  ];
  const box = $("#report-summary");
  box.replaceChildren(...items.map(([k, v]) => el("div", {}, el("span", { class: "muted" }, k), el("b", {}, v))));
  const byCond = Object.entries(a.percent_correct ?? {});
  const byCoupling = Object.entries(a.transparency_by_coupling ?? {});
  $("#report-detail").replaceChildren(
    ...byCond.map(([c, v]) =>
      el("div", {}, `${c}: ${(100 * v.p).toFixed(1)} % of ${v.n} (95 % CI ${(100 * v.ci95[0]).toFixed(0)}–${(100 * v.ci95[1]).toFixed(0)} %)`),
    ),
    ...byCoupling.map(([c, m]) =>
      el("div", {}, `${c}: rms ΔT ${fmt(m.rms_temperature_error_c, 3)} °C, rms Δφ ${fmt(m.rms_flux_error_w, 3)} W, lag ${fmt(m.lag_s, 3)} s`),
    ),
  );
}

function median(xs) {
  if (!xs.length) return NaN;
  const s = [...xs].sort((a, b) => a - b);
  const m = s.length >> 1;
  return s.length % 2 ? s[m] : (s[m - 1] + s[m]) / 2;
}

function renderExports(id) {
  const links = [
    ["CSV", EP.sessionExport(id, "csv")],
    ["JSON", EP.sessionExport(id, "json")],
    ["BIDS", EP.sessionExport(id, "bids")],
    ["ZIP", EP.sessionExport(id, "zip")],
  ];
  $("#exports").replaceChildren(...links.map(([label, href]) => el("a", { href, download: "", "data-format": label.toLowerCase() }, `Export ${label}`)));
}

/** The catalogue's groups by material (GET /api/sim/materials), fetched once. */
let groups = null;
async function materialGroups() {
  if (!groups) groups = new Map((await get(EP.materials)).map((m) => [m.name, m.group]));
  return groups;
}

/** Identification protocols: the identifier's confusion matrix beside the subject's (machine.js). */
async function showMachineConfusion(id, trials, analysis, human) {
  const box = $("#machine-confusion-box");
  const canvas = $("#confusion-machine");
  box.hidden = analysis?.kind !== "identification";
  if (box.hidden) return;
  try {
    const [events, g] = await Promise.all([get(EP.sessionEvents(id, "info")), materialGroups()]);
    const m = machineConfusion(trials, events.items ?? events, (name) => g.get(name), human?.labels ?? []);
    drawConfusion(canvas, m);
    canvas.dataset.labels = JSON.stringify(m.labels);
    canvas.dataset.matrix = JSON.stringify(m.matrix);
    const pc = m.n ? ` (${((100 * m.nCorrect) / m.n).toFixed(1)} %)` : "";
    $("#machine-summary").textContent = `machine: ${m.nCorrect} / ${m.n} correct${pc}, ${m.decided} decided`;
  } catch (err) {
    showAnswer($("#machine-summary"), err);
  }
}

export async function showReport(id, plots) {
  const [trialsRes, analysis] = await Promise.all([
    get(EP.sessionTrials(id)),
    get(EP.sessionReport(id)).catch((err) => {
      showAnswer($("#report-answer"), err);
      return null;
    }),
  ]);
  const trials = trialsRes.items ?? trialsRes;
  renderSummary(trials, analysis);
  const human = analysis?.confusion?.matrix ? analysis.confusion : confusion(trials);
  drawConfusion($("#confusion"), human);
  await showMachineConfusion(id, trials, analysis, human);
  const lv = analysis?.levels;
  const points = lv ? { x: lv.x, p: lv.x.map((_, i) => lv.k[i] / lv.n[i]), n: lv.n } : psychometricPoints(trials);
  const fit = analysis?.psychometric_fit && !analysis.psychometric_fit.error ? analysis.psychometric_fit : null;
  $("#psychometric").closest(".card").hidden = points.x.length === 0;
  if (points.x.length) drawPsychometric($("#psychometric"), points, fit);
  $("#psy-fit").textContent = fit
    ? `${fit.family}: α=${fmt(fit.alpha, 3)} β=${fmt(fit.beta, 3)} guess=${fmt(fit.guess, 2)} lapse=${fmt(fit.lapse, 3)} threshold=${fmt(fit.threshold, 3)}`
    : analysis?.psychometric_fit?.error
      ? `fit failed: ${analysis.psychometric_fit.error}`
      : "no psychometric fit for this protocol (constant stimuli with 3+ levels)";
  const tracks = staircaseTracks(trials, analysis?.adaptive);
  $("#staircase").closest(".card").hidden = tracks.names.length === 0;
  if (tracks.names.length) drawStaircase($("#staircase"), tracks);
  renderTrialTable(trials, plots);
  renderExports(id);
  document.body.dataset.reportSession = String(id);
}

export function initReport({ plots }) {
  const sel = $("#report-session");
  const refresh = async () => {
    if (!sel.value) return;
    try {
      await showReport(Number(sel.value), plots);
    } catch (err) {
      showAnswer($("#report-summary"), err);
    }
  };
  $("#report-refresh").addEventListener("click", refresh);
  sel.addEventListener("change", refresh);
  document.addEventListener("teletherm:tab", async (ev) => {
    if (ev.detail !== "report") return;
    const want = sel.value || window.teletherm.currentSession?.();
    const items = await loadSessionsInto(sel, want).catch(() => []);
    // Nothing chosen yet (the <select> falls back to its first option): open the newest session.
    if (items.length && !items.some((s) => String(s.id) === String(want))) {
      sel.value = String(Math.max(...items.map((s) => Number(s.id))));
    }
    refresh();
  });
}
