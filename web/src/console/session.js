/**
 * The session panel: create a subject and a session from a protocol, show the subject's join
 * code and QR code, run the trial sequence and watch the answers arrive.
 *
 * The runner's snapshot (GET /api/sessions/{id}/status, docs/api.md) says what to do next:
 * `instruction` (e.g. which object to place at the slave), `awaiting_confirm`, the current
 * trial's state and stimulus. It is polled twice a second while the Session tab is open or a
 * session is live; the trial list (with the answers) is refreshed when the snapshot changes.
 */
import { get, post } from "../lib/api.js";
import { $, el, fmt, showAnswer } from "../lib/dom.js";
import { EP } from "../lib/endpoints.js";
import { renderQr } from "../lib/qr.js";

const LIVE = new Set(["running", "paused"]);
const cur = { id: null, snapshot: null, key: "", answered: new Set(), timer: 0, limitedTimer: 0 };
/** id -> display name, for the session lists (sessions carry only the ids). */
export const names = { subjects: new Map(), protocols: new Map() };

/** A stimulus as the experimenter should read it (never sent to the subject). */
export function stimulusText(st) {
  if (!st) return "";
  if (Array.isArray(st)) return st.map(stimulusText).join(" | ");
  // A trial's stored stimulus: {kind: "intervals", intervals: [...], names: [...]} or a ramp.
  if (Array.isArray(st.intervals)) return st.intervals.map(stimulusText).join(" | ");
  if (Array.isArray(st.names)) return st.names.join(" | ");
  if (Array.isArray(st.stimuli)) return st.stimuli.map(stimulusText).join(" | ");
  if (st.label) return st.temp_c != null ? `${st.label} @ ${fmt(st.temp_c, 1)} °C` : st.label;
  if (st.material || st.effusivity != null) {
    // A virtual object of a set effusivity keeps its template material's name: show both.
    const what = st.effusivity != null ? `${st.material ? `${st.material} ` : ""}e=${fmt(st.effusivity, 0)}` : st.material;
    return st.temp_c != null || st.object_temp_c != null ? `${what} @ ${fmt(st.temp_c ?? st.object_temp_c, 1)} °C` : what;
  }
  if (st.ramp || st.direction) return `ramp ${st.direction ?? st.ramp?.direction ?? ""}`;
  return JSON.stringify(st);
}

async function loadLists() {
  const [subjects, protocols] = await Promise.all([get(EP.subjects), get(EP.protocols)]);
  const subs = subjects.items ?? subjects;
  const prots = protocols.items ?? protocols;
  for (const x of subs) names.subjects.set(x.id, x.code);
  for (const p of prots) names.protocols.set(p.id, `${p.name} v${p.version}`);
  const keep = [$("#session-subject").value, $("#session-protocol").value];
  $("#session-subject").replaceChildren(...subs.map((s) => el("option", { value: s.id }, s.code)));
  $("#session-protocol").replaceChildren(
    ...prots.map((p) => el("option", { value: p.id }, `${p.name} v${p.version} (${p.kind})`)),
  );
  if (keep[0]) $("#session-subject").value = keep[0];
  if (keep[1]) $("#session-protocol").value = keep[1];
  return { subs, prots };
}

async function loadSessionsInto(select, selectedId) {
  await loadLists().catch(() => null);
  const r = await get(EP.sessions);
  const items = r.items ?? r;
  select.replaceChildren(
    ...items.map((s) =>
      el("option", { value: s.id, selected: String(s.id) === String(selectedId) }, `#${s.id} ${names.subjects.get(s.subject_id) ?? ""} · ${names.protocols.get(s.protocol_id) ?? ""} (${s.state})`),
    ),
  );
  return items;
}

function joinUrl(code) {
  return `${location.origin}/s/${encodeURIComponent(code)}`;
}

function showJoin(session) {
  const code = session.join_code;
  $("#join-code").textContent = code ?? "—";
  $("#join-code").dataset.code = code ?? "";
  $("#join-url").textContent = code ? joinUrl(code) : "";
  if (code) renderQr($("#qr"), joinUrl(code));
  else $("#qr").replaceChildren();
}

export async function selectSession(id) {
  cur.id = id;
  cur.key = "";
  cur.answered = new Set();
  const s = await get(EP.session(id));
  const subj = names.subjects.get(s.subject_id) ?? `subject ${s.subject_id}`;
  const prot = names.protocols.get(s.protocol_id) ?? `protocol ${s.protocol_id}`;
  $("#run-session").textContent = `#${id} · ${subj} · ${prot}`;
  showJoin(s);
  await refresh();
}

/** Why a session is held (runner.py "Holds"), and what the experimenter must do. */
export function holdText(h) {
  const why = h.kind === "stall" ? "the control loop stopped ticking" : `safety stop (${h.cause})`;
  const trial = h.trial_id == null ? "" : h.trial_repeated ? " The interrupted trial is not scored and will be presented again." : " The trial in its inter-trial interval was kept.";
  const next = h.kind === "stall" ? "Resume once the loop ticks again (see the status bar)." : "Reset the e-stop/trip in the Safety panel, then Resume.";
  return `PAUSED — ${why}${h.message ? `: ${h.message}` : ""}.${trial}\n${next}`;
}

/**
 * A `limited` event of the loop (docs/api.md: the supervisor clipped the rendering) in words.
 * The stimulus was not rendered as the protocol asked: the experimenter must see it at once,
 * and the trial is flagged in the answers and the report (its `metrics.limited_events`).
 */
export function limitedText(ev) {
  const v = ev.values ?? {};
  const going = v.ongoing ? "still clipped" : "clipped";
  return `Rendering ${going} on the ${ev.side ?? "display"} by ${ev.cause} for ${fmt(v.duration_s, 2)} s (requested ${fmt(v.requested, 2)}, rendered ${fmt(v.rendered, 2)}): this trial's stimulus was not rendered as asked.`;
}

function showLimited(ev) {
  const note = $("#limited-note");
  note.textContent = limitedText(ev);
  note.hidden = false;
  clearTimeout(cur.limitedTimer);
  cur.limitedTimer = setTimeout(() => (note.hidden = true), 15_000);
}

function setButtons(snap) {
  const st = snap?.state;
  const trial = snap?.trial;
  $("#trial-start").disabled = st !== "created";
  $("#trial-confirm").disabled = !(snap?.awaiting_confirm);
  $("#trial-pause").disabled = st !== "running";
  $("#trial-resume").disabled = st !== "paused";
  $("#trial-repeat").disabled = !LIVE.has(st) || !trial || trial.answered;
  $("#trial-skip").disabled = !LIVE.has(st) || !trial;
  $("#trial-abort").disabled = !(LIVE.has(st) || st === "created");
}

function renderSnapshot(snap) {
  cur.snapshot = snap;
  const t = snap.trial;
  $("#trial-index").textContent = t ? `${t.index + 1}${t.n_intervals > 1 ? ` · interval ${t.interval + 1}/${t.n_intervals}` : ""}${t.practice ? " (practice)" : ""}` : "—";
  $("#trial-state").textContent = `${snap.state}${t ? ` / ${t.state}` : ""}`;
  let place = snap.instruction || "";
  if (t && t.state === "response") place = `Waiting for the subject's answer — presented: ${stimulusText(t.stimulus)}`;
  else if (t && t.state === "inter_trial") place = "Inter-trial interval…";
  if (!place && t) place = `stimulus: ${stimulusText(t.stimulus)}`;
  if (!place) place = snap.state === "created" ? "Press Start when the subject has joined." : snap.state;
  if (snap.error) place += `\nerror: ${snap.error}`;
  $("#place-next").textContent = place;
  const hold = $("#session-hold");
  hold.hidden = !snap.hold;
  hold.textContent = snap.hold ? holdText(snap.hold) : "";
  $("#place-next").classList.toggle("confirm", Boolean(snap.awaiting_confirm));
  setButtons(snap);
}

function renderTrials(trials) {
  const body = $("#answers tbody");
  const rows = trials
    .filter((t) => t.response || t.answer != null)
    .map((t) => {
      const r = t.response ?? t;
      const isNew = !cur.answered.has(t.id);
      cur.answered.add(t.id);
      const clipped = Boolean(t.metrics?.limited_events);
      return el(
        "tr",
        { class: `${isNew ? "flash" : ""}${clipped ? " clipped" : ""}`, dataset: { trial: t.id }, title: clipped ? `rendering clipped for ${fmt(t.metrics.limited_s, 2)} s` : "" },
        el("td", {}, t.index + 1),
        el("td", {}, stimulusText(t.stimulus)),
        el("td", {}, r.answer),
        el("td", {}, r.correct == null ? "–" : r.correct ? "✓" : "✗"),
        el("td", {}, fmt(r.reaction_time_s, 2)),
        el("td", {}, fmt(r.confidence, 0)),
      );
    });
  body.replaceChildren(...rows.reverse());
}

async function refresh() {
  if (cur.id == null) return;
  let snap;
  try {
    // GET /api/sessions/{id}: the stored row, with `live` (the runner's snapshot) while it runs.
    const detail = await get(EP.session(cur.id));
    snap = detail.live ?? { session_id: detail.id, state: detail.state, trial: null, trials_started: null };
    if (detail.join_code !== undefined && detail.join_code !== $("#join-code").dataset.code) showJoin(detail);
  } catch (err) {
    showAnswer($("#run-answer"), err);
    return;
  }
  renderSnapshot(snap);
  const key = JSON.stringify([snap.state, snap.trials_started, snap.trial?.state, snap.trial?.answered]);
  if (key !== cur.key) {
    cur.key = key;
    const trials = await get(EP.sessionTrials(cur.id));
    renderTrials(trials.items ?? trials);
    document.dispatchEvent(new CustomEvent("teletherm:session-changed", { detail: { id: cur.id, snap } }));
  }
}

async function action(name) {
  if (cur.id == null) return;
  try {
    await post(EP.sessionAction(cur.id, name));
    showAnswer($("#run-answer"), `${name}: ok`);
  } catch (err) {
    showAnswer($("#run-answer"), err);
  }
  await refresh();
}

export function initSession() {
  loadLists().catch((err) => showAnswer($("#session-answer"), err));

  $("#subject-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const form = ev.currentTarget;
    try {
      const s = await post(EP.subjects, { code: $("#subject-code").value.trim(), consent: $("#subject-consent").checked });
      showAnswer($("#session-answer"), `subject ${s.code} created`, form);
      await loadLists();
      $("#session-subject").value = String(s.id);
    } catch (err) {
      showAnswer($("#session-answer"), err, form);
    }
  });

  $("#session-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const form = ev.currentTarget;
    const body = {
      subject_id: Number($("#session-subject").value),
      protocol_id: Number($("#session-protocol").value),
    };
    const notes = $("#session-notes").value.trim();
    if (notes) body.notes = notes;
    try {
      const s = await post(EP.sessions, body);
      showAnswer($("#session-answer"), `session #${s.id} created; join code ${s.join_code}`, form);
      await selectSession(s.id);
    } catch (err) {
      showAnswer($("#session-answer"), err, form);
    }
  });

  for (const [id, name] of [
    ["#trial-start", "start"],
    ["#trial-confirm", "confirm"],
    ["#trial-pause", "pause"],
    ["#trial-resume", "resume"],
    ["#trial-repeat", "repeat"],
    ["#trial-skip", "skip"],
    ["#trial-abort", "abort"],
  ]) {
    $(id).addEventListener("click", () => action(name));
  }
  document.addEventListener("teletherm:event", (e) => {
    if (e.detail?.type === "event" && e.detail.event === "limited") showLimited(e.detail);
  });
  setButtons(null);
  window.teletherm.currentSession = () => cur.id;
  window.teletherm.selectSession = selectSession; // tests and the report tab pick a session
  cur.timer = setInterval(() => {
    if (cur.id != null && (LIVE.has(cur.snapshot?.state) || !$("[data-panel=session]").hidden)) refresh();
  }, 500);
}

export { loadSessionsInto };
