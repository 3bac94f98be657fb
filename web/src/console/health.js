/**
 * Render GET /api/health (issue 5): loop rate and lateness, each board link's counters, the
 * safety state with its latched faults. The fault banner stays up while any fault is latched.
 * A fault's words and the remote link's badge and table are lib/health.js (a station's page
 * shows them too).
 */
import { $, badge, el, fmt } from "../lib/dom.js";
import { faultText, renderRemoteLink } from "../lib/health.js";

const SHORT = {
  connected: "up",
  frames_rx: "rx",
  frames_tx: "tx",
  crc_errors: "crc",
  decode_errors: "decode",
  lost_frames: "lost",
  reconnects: "reconn",
};

/**
 * The identifier's worker (health's `identification`): how far behind the samples it is, what it
 * dropped or abandoned, and how late its answers came (touch reaching the server -> event).
 * "warn" when answers come later than the deadline or samples were lost; "bad" on errors.
 */
export function renderIdentifierHealth(ident) {
  const box = $("#id-worker");
  if (!box) return;
  if (!ident) {
    box.textContent = "";
    box.dataset.level = "";
    return;
  }
  const lat = ident.latency_s || {};
  const cpu = ident.cpu_s_per_contact || {};
  const parts = [
    `identifier: backlog ${fmt(ident.backlog_s, 2)} s (${ident.backlog_batches ?? 0} batches)`,
    lat.n ? `answer after p50 ${fmt(lat.median, 2)} / p95 ${fmt(lat.p95, 2)} / max ${fmt(lat.max, 2)} s` : "no answer yet",
    cpu.median != null ? `CPU ${fmt(cpu.median, 2)} s/contact` : null,
    `dropped ${ident.dropped_batches ?? 0} · holes ${ident.holes ?? 0} · abandoned ${ident.contacts_abandoned ?? 0}`,
    ident.decided_at_deadline ? `forced at deadline ${ident.decided_at_deadline}` : null,
    ident.errors ? `ERRORS ${ident.errors}` : null,
    ident.running === false ? "WORKER STOPPED" : null,
  ].filter(Boolean);
  box.textContent = parts.join(" · ");
  const late = lat.max != null && ident.deadline_s != null && lat.max > ident.deadline_s + 0.25;
  box.dataset.level =
    ident.errors || ident.running === false ? "bad" : late || ident.holes || ident.backlog_s > 0.5 ? "warn" : "ok";
}

export function renderHealth(h) {
  if (!h) return;
  renderIdentifierHealth(h.identification);
  renderRemoteLink(h.link);
  badge("#mode-badge", `mode ${h.mode ?? "?"}`, h.mode === "sim" ? "warn" : "ok");
  const s = h.safety || {};
  const faults = Array.isArray(s.faults) ? s.faults : s.faults ? Object.values(s.faults) : [];
  const stateText = s.estop ? "E-STOPPED" : String(s.state ?? "?");
  const level = s.estop || faults.length ? "bad" : /ok|run|normal|armed|idle|safe/i.test(String(s.state)) ? "ok" : "warn";
  badge("#safety-badge", `safety ${stateText}`, level);
  $("#safety-state").textContent = String(s.state ?? "?");
  $("#estop-state").textContent = s.estop ? "ENGAGED" : "released";
  $("#estop").classList.toggle("engaged", Boolean(s.estop));
  $("#fault-list").replaceChildren(...faults.map((f) => el("li", {}, faultText(f))));
  const banner = $("#fault-banner");
  if (s.estop || faults.length) {
    banner.hidden = false;
    banner.textContent = s.estop
      ? `E-STOP engaged — drive off. ${faults.map(faultText).join(" · ")}  Reset in the Safety panel when safe.`
      : `Latched fault: ${faults.map(faultText).join(" · ")}`;
  } else banner.hidden = true;

  const loop = h.loop || {};
  const progress = loop.progress || {};
  const stall = $("#stall-banner");
  if (stall) {
    const late = h.status === "stalled";
    stall.hidden = !late;
    stall.textContent = late
      ? `Control loop STALLED: ${(h.reasons || progress.reasons || []).join(" · ")} — a running session is paused.`
      : "";
  }
  const lat = loop.lateness_us || {};
  const ticks = loop.ticks ?? 0;
  const missed = loop.missed_deadlines ?? 0;
  const missedPct = ticks ? (100 * missed) / ticks : 0;
  const stalled = h.status === "stalled";
  badge(
    "#loop-badge",
    stalled
      ? `loop STALLED · no tick for ${fmt(progress.since_tick_s, 1)} s`
      : `loop ${fmt(loop.rate_hz, 0)} Hz · p99 ${fmt(lat.p99, 0)} µs · missed ${missed}`,
    stalled || missedPct > 1 || progress.state === "late" ? "bad" : missedPct > 0.1 ? "warn" : "ok",
  );
  const rows = [
    ["status", h.status],
    ["progress", progress.state],
    ["measured (Hz)", progress.tick_rate_hz],
    ["missed (last 5 s)", progress.missed_fraction == null ? undefined : `${(100 * progress.missed_fraction).toFixed(2)} %`],
    ["since last tick (s)", progress.since_tick_s],
    ["rate (Hz)", loop.rate_hz],
    ["ticks", ticks],
    ["missed deadlines", `${missed} (${missedPct.toFixed(3)} %)`],
    ["overruns", loop.overruns],
    ["lateness p50 (µs)", lat.p50],
    ["lateness p99 (µs)", lat.p99],
    ["lateness max (µs)", lat.max],
    ["compute p99 (µs)", loop.compute_us?.p99],
  ].filter(([, v]) => v !== undefined && v !== null);
  $("#loop-health").replaceChildren(
    el("tr", {}, el("th", {}, "loop"), el("th", {}, "")),
    ...rows.map(([k, v]) => el("tr", {}, el("td", {}, k), el("td", {}, fmt(v, 1)))),
  );

  const links = h.links || {};
  const entries = Array.isArray(links) ? links.map((l, i) => [l.name ?? l.side ?? String(i), l]) : Object.entries(links);
  const cols = ["connected", "frames_rx", "frames_tx", "crc_errors", "decode_errors", "lost_frames", "reconnects"];
  const present = cols.filter((c) => entries.some(([, l]) => l && l[c] !== undefined));
  $("#link-health").replaceChildren(
    el("tr", {}, el("th", {}, "link"), ...present.map((c) => el("th", { title: c }, SHORT[c] ?? c))),
    ...entries.map(([name, l]) =>
      el(
        "tr",
        {},
        el("td", {}, name),
        ...present.map((c) => el("td", {}, typeof l[c] === "boolean" ? (l[c] ? "yes" : "NO") : fmt(l[c], 0))),
      ),
    ),
  );
}
