/**
 * "Calibrate station": the identification calibration step, in the identification panel
 * (issue 9; the server side is docs/api.md "Identification calibration").
 *
 * The experimenter touches a known object (a real one, or the simulator's touch controls), holds
 * it about a second, picks the object here (a catalogue material from GET /api/sim/materials, or
 * a custom name and effusivity) and presses "Use last contact": the server labels the slave's
 * last completed contact with it. With two or more contacts, "Fit & save" fits the sensing chain,
 * stores it for the station and applies it to the next contact. Every refusal is the server's
 * own message, shown as it comes (lib/api.js turns FastAPI's 422 into "field: message").
 *
 * Experimenter only: the subject page never loads this module.
 */
import { api, get, post } from "../lib/api.js";
import { $, el, fmt, showAnswer } from "../lib/dom.js";
import { EP } from "../lib/endpoints.js";

const CAL = "/api/identification/calibration";
const CAL_CONTACTS = `${CAL}/contacts`;
const CAL_FIT = `${CAL}/fit`;
const CUSTOM = "__custom__";
/** After a touch, when the server holds the contact as complete (its recorder keeps 1.2 s). */
const HELD_COMPLETE_MS = 1400;
const AFTER_RELEASE_MS = 300;
const POLL_IN_CONTACT_MS = 500;

/** 4.9e-4 -> "4.9×10⁻⁴" (resistances are small numbers). */
function sci(x, digits = 1) {
  if (x == null || !Number.isFinite(Number(x))) return "–";
  const [m, e] = Number(x).toExponential(digits).split("e");
  const sup = String(Number(e)).replace(/[-0-9]/g, (c) => "⁻⁰¹²³⁴⁵⁶⁷⁸⁹"["-0123456789".indexOf(c)]);
  return `${m}×10${sup}`;
}

function when(iso) {
  return iso ? String(iso).replace("T", " ").replace(/\+00:00$/, " UTC") : "";
}

/** The stored calibration, one line; plus any warnings of the fit just made. */
function renderResult(state, warnings = []) {
  const box = $("#cal-result");
  const status = $("#cal-status");
  box.dataset.calibrated = String(Boolean(state.calibrated));
  box.dataset.gain = state.flux_gain ?? "";
  if (!state.calibrated) {
    status.textContent = state.error ? "· stored calibration unusable" : "· not calibrated (defaults)";
    box.replaceChildren(
      el("div", { class: "muted" }, state.error ? `unusable: ${state.error}` : `station ${state.station}: defaults (gain ${fmt(state.flux_gain, 3)}, R ${sci(state.r_series_m2k_w)} m² K/W)`),
    );
    return;
  }
  status.textContent = `· gain ${fmt(state.flux_gain, 3)}${state.applied ? "" : " (not applied)"}`;
  box.replaceChildren(
    el(
      "div",
      { "data-testid": "cal-fitted" },
      `station ${state.station}: flux gain ${fmt(state.flux_gain, 3)} · R ${sci(state.r_series_m2k_w)} ± ${sci(state.r_series_sd_m2k_w)} m² K/W`,
    ),
    el(
      "div",
      { class: "muted" },
      `χ²/point ${fmt(state.chi2_per_point, 2)} · from ${(state.contacts || []).join(", ")} · ${when(state.fitted_at)}`,
      state.applied ? " · in use" : " · not in use",
    ),
    ...warnings.map((w) => el("div", { class: "cal-warn" }, w)),
  );
}

function renderPending(state) {
  const items = (state.pending || []).map((p) =>
    el(
      "li",
      { dataset: { seq: p.seq, name: p.name } },
      `#${p.seq} ${p.name} · e = ${fmt(p.effusivity, 0)} · ${fmt(p.duration_s, 2)} s${p.released ? "" : " (held)"}`,
    ),
  );
  $("#cal-contacts").replaceChildren(...items);
  const n = items.length;
  $("#cal-fit").textContent = `Fit & save (${n} contact${n === 1 ? "" : "s"})`;
  const last = state.last_contact;
  const taken = last && (state.pending || []).some((p) => p.seq === last.seq);
  $("#cal-last").textContent = state.contact_in_progress
    ? "contact in progress…"
    : last
      ? `last contact #${last.seq}, ${fmt(last.duration_s, 2)} s${taken ? " (captured)" : ""}`
      : "no contact yet";
}

function render(state, warnings) {
  renderPending(state);
  renderResult(state, warnings);
}

async function loadObjects() {
  const materials = await get(EP.materials);
  const groups = new Map();
  for (const m of materials) {
    if (!groups.has(m.group)) groups.set(m.group, []);
    groups.get(m.group).push(m);
  }
  $("#cal-object").replaceChildren(
    ...[...groups].map(([group, ms]) =>
      el(
        "optgroup",
        { label: group.replaceAll("_", " ") },
        ...ms.map((m) => el("option", { value: m.name, title: m.source }, `${m.name} (e ${Math.round(m.effusivity)})`)),
      ),
    ),
    el("option", { value: CUSTOM }, "custom object…"),
  );
}

/** The request body for the chosen object. */
function label() {
  const choice = $("#cal-object").value;
  if (choice !== CUSTOM) return { material: choice };
  const raw = $("#cal-effusivity").value.trim();
  return { name: $("#cal-name").value.trim() || null, effusivity: raw === "" ? null : Number(raw) };
}

export function initCalibration() {
  const box = $("#cal-box");
  if (!box) return;
  const answer = $("#cal-answer");
  const form = $("#cal-form");
  let refreshTimer = 0;

  const refresh = async () => {
    try {
      const state = await get(CAL);
      render(state);
      // The server marks a contact complete once its identifier worker has seen 1.2 s of it;
      // that worker may lag the contact event (a final fit, a loaded machine): ask again.
      if (state.contact_in_progress) refreshSoon(POLL_IN_CONTACT_MS);
    } catch (err) {
      showAnswer(answer, err);
    }
  };
  const refreshSoon = (ms) => {
    clearTimeout(refreshTimer);
    refreshTimer = setTimeout(refresh, ms);
  };

  $("#cal-object").addEventListener("change", () => {
    const custom = $("#cal-object").value === CUSTOM;
    for (const l of box.querySelectorAll(".cal-custom")) l.hidden = !custom;
  });
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    try {
      const r = await post(CAL_CONTACTS, label());
      render(r);
      showAnswer(answer, `captured contact #${r.captured.seq} as ${r.captured.name}`, form);
    } catch (err) {
      showAnswer(answer, err, form);
    }
  });
  $("#cal-fit").addEventListener("click", async () => {
    const btn = $("#cal-fit");
    btn.disabled = true;
    answer.className = "answer";
    answer.textContent = "fitting…";
    try {
      const r = await post(CAL_FIT);
      render(r, r.warnings || []);
      showAnswer(answer, `saved and applied: flux gain ${fmt(r.fitted.flux_gain, 3)}, R ${sci(r.fitted.r_series_m2k_w)} m² K/W`);
    } catch (err) {
      showAnswer(answer, err);
    } finally {
      btn.disabled = false;
    }
  });
  $("#cal-discard").addEventListener("click", async () => {
    try {
      const r = await api("DELETE", CAL_CONTACTS);
      render(r);
      showAnswer(answer, `discarded ${r.discarded} contact${r.discarded === 1 ? "" : "s"}`);
    } catch (err) {
      showAnswer(answer, err);
    }
  });
  // Keep "last contact" current: a contact is complete when released, or held past 1.2 s.
  document.addEventListener("teletherm:event", (e) => {
    const ev = e.detail || {};
    if (ev.type !== "event" || ev.event !== "contact") return;
    refreshSoon(ev.contact ? HELD_COMPLETE_MS : AFTER_RELEASE_MS);
  });
  box.addEventListener("toggle", () => box.open && refresh());

  loadObjects().catch((err) => showAnswer(answer, err));
  refresh();
}
