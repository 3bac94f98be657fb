/**
 * A station's own status page (issue 17 item 5): what a slave station — the robot finger in
 * another room — shows whoever stands beside it: its role, safety state and latched faults, its
 * loop, the link to the master (delay, jitter, loss, clock offset, the master's safety), and an
 * E-STOP that is never refused (POST /api/control/estop, no credentials needed). It runs
 * nothing else: experiments, couplings and resets belong to the master's console. Polls
 * GET /api/health twice a second (docs/api.md), the only API it uses besides the e-stop.
 */
import "./station.css";
import { get, post } from "../lib/api.js";
import { $, el, fmt } from "../lib/dom.js";
import { EP } from "../lib/endpoints.js";
import { faultText, renderRemoteLink } from "../lib/health.js";

function render(h) {
  const link = h.link ?? null;
  $("#role").textContent = link ? `· ${link.role} · ${h.mode}` : `· one host · ${h.mode}`;
  const s = h.safety ?? {};
  const state = s.estop ? "E-STOP" : String(s.state ?? "?").toUpperCase();
  const box = $("#safety");
  box.textContent = state;
  box.className = `big ${s.estop || s.state === "tripped" ? "bad" : s.state === "ok" ? "ok" : "warn"}`;
  $("#faults").replaceChildren(...(s.faults ?? []).map((f) => el("li", {}, faultText(f))));
  const loop = h.loop ?? {};
  const p = loop.progress ?? {};
  $("#loop").textContent =
    `${fmt(loop.rate_hz, 0)} Hz · ${p.state ?? "?"} · ticks ${loop.ticks ?? "?"} · missed ${loop.missed_deadlines ?? "?"}` +
    ` · lateness p99 ${fmt(loop.lateness_us?.p99, 0)} µs · ${loop.policy ?? ""}`;
  $("#no-link").hidden = Boolean(link);
  renderRemoteLink(link);
}

async function poll() {
  try {
    render(await get(EP.health));
  } catch (err) {
    $("#safety").textContent = `no answer: ${err.message ?? err}`;
    $("#safety").className = "big bad";
  }
}

async function estop(source) {
  try {
    const r = await post(EP.estop, { reason: `station page ${source}` });
    $("#estop-answer").textContent = `stopped at tick ${r?.tick ?? "?"}`;
  } catch (err) {
    $("#estop-answer").textContent = `e-stop: ${err.message ?? err}`;
  }
  poll();
}

$("#estop").addEventListener("click", () => estop("button"));
window.addEventListener("keydown", (ev) => {
  if (ev.key === "Escape") estop("key Esc");
});
poll();
setInterval(poll, 500);
