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

function drawConfusion(canvas, { labels, matrix }) {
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

function drawPsychometric(container, points, fit) {
  const curve = fit?.curve ?? null; // {x: [...], p|y: [...]}
  const xs = [...new Set([...points.x, ...(curve?.x ?? [])])].sort((a, b) => a - b);
  const px = xs.map((x) => {
    const i = points.x.indexOf(x);
    return i >= 0 ? points.p[i] : null;
  });
  const cy = curve ? xs.map((x) => {
    const i = curve.x.indexOf(x);
    return i >= 0 ? (curve.p ?? curve.y)[i] : null;
  }) : xs.map(() => null);
  const data = [xs, px, cy];
  if (charts.psy) charts.psy.destroy();
  charts.psy = new uPlot(
    {
      width: chartWidth(container),
      height: 200,
      scales: { x: { time: false }, y: { range: [0, 1] } },
      axes: [{ ...DARK_AXIS, label: "intensity" }, { ...DARK_AXIS, label: "P(correct)" }],
      series: [
        {},
        { label: "observed", stroke: "#ff8a3d", paths: () => null, points: { show: true, size: 8, fill: "#ff8a3d" } },
        { label: "fit", stroke: "#3db5ff", width: 2, spanGaps: true, points: { show: false } },
      ],
    },
    data,
    container,
  );
}

/** Each staircase's intensity, trial by trial. */
export function staircaseTracks(trials) {
  const names = [...new Set(trials.filter((t) => t.staircase && t.intensity != null).map((t) => t.staircase))];
  const ordered = trials.filter((t) => t.staircase && t.intensity != null).sort((a, b) => a.index - b.index);
  const x = ordered.map((t) => t.index + 1);
  const series = names.map((n) => ordered.map((t) => (t.staircase === n ? t.intensity : null)));
  return { names, x, series };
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
    el("tr", {}, ...["#", "stimulus", "answer", "ok", "RT s", ...METRIC_KEYS.map((k) => k.replace(/_/g, " ")), ""].map((h) => el("th", {}, h))),
  );
  table.querySelector("tbody").replaceChildren(
    ...trials.map((t) => {
      const m = t.metrics ?? {};
      const r = t.response;
      return el(
        "tr",
        { dataset: { trial: t.id } },
        el("td", {}, t.index + 1),
        el("td", {}, stimulusText(t.stimulus)),
        el("td", {}, r?.answer ?? "–"),
        el("td", {}, r?.correct == null ? "–" : r.correct ? "✓" : "✗"),
        el("td", {}, fmt(r?.reaction_time_s, 2)),
        ...METRIC_KEYS.map((k) => el("td", {}, typeof m[k] === "boolean" ? (m[k] ? "yes" : "NO") : fmt(m[k], 3))),
        el("td", {}, el("button", { type: "button", class: "replay", onclick: () => replay(t, plots) }, "replay")),
      );
    }),
  );
}

/** Fetch a trial's stored samples and show them on the live plots. */
async function replay(trial, plots) {
  try {
    const cols = await get(EP.trialSamples(trial.id, "json"));
    const data = cols.data ?? cols.columns ?? cols;
    plots.replay(data, `trial ${trial.index + 1} (${stimulusText(trial.stimulus)})`);
    window.scrollTo({ top: 0 });
  } catch (err) {
    showAnswer($("#report-summary"), err);
  }
}

function renderSummary(trials, analysis) {
  const ans = answered(trials);
  const scored = ans.filter((t) => t.response.correct != null);
  const pc = scored.length ? (100 * scored.filter((t) => t.response.correct).length) / scored.length : NaN;
  const a = analysis ?? {};
  const items = [
    ["percent correct", Number.isFinite(pc) ? `${pc.toFixed(1)} %` : "–"],
    ["answered", `${ans.length} / ${trials.length}`],
    ["d′", fmt(a.d_prime ?? a.dprime, 2)],
    ["threshold", fmt(a.threshold ?? a.staircase_threshold ?? a.psychometric?.threshold, 3)],
    ["median RT", fmt(median(ans.map((t) => t.response.reaction_time_s).filter((v) => v != null)), 2) + " s"],
    ["state", a.state ?? ""],
  ];
  $("#report-summary").className = "summary";
  $("#report-summary").replaceChildren(...items.map(([k, v]) => el("div", {}, el("span", { class: "muted" }, k), el("b", {}, v))));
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

export async function showReport(id, plots) {
  const [trialsRes, analysis] = await Promise.all([
    get(EP.sessionTrials(id)),
    get(EP.sessionReport(id)).catch(() => null),
  ]);
  const trials = trialsRes.items ?? trialsRes;
  renderSummary(trials, analysis);
  drawConfusion($("#confusion"), analysis?.confusion?.matrix ? analysis.confusion : confusion(trials));
  const fit = analysis?.psychometric ?? analysis?.fit ?? null;
  drawPsychometric($("#psychometric"), psychometricPoints(trials), fit);
  $("#psy-fit").textContent = fit?.params
    ? Object.entries(fit.params).map(([k, v]) => `${k}=${fmt(v, 3)}`).join("  ")
    : "fit: none from the server for this session";
  drawStaircase($("#staircase"), staircaseTracks(trials));
  renderTrialTable(trials, plots);
  renderExports(id);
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
    const items = await loadSessionsInto(sel, sel.value || window.teletherm.currentSession?.()).catch(() => []);
    if (!sel.value && items.length) sel.value = String(items[items.length - 1].id);
    refresh();
  });
}
