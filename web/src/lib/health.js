/**
 * What of GET /api/health (docs/api.md) both the console (console/health.js) and a station's own
 * page (station/main.js) render: a latched fault in words, and the link to the other station.
 */
import { $, badge, el, fmt } from "./dom.js";

/** A fault may arrive as a string or as {code|kind, message|reason|cause, ...}. */
export function faultText(f) {
  if (f == null) return "";
  if (typeof f === "string") return f;
  const name = f.code ?? f.kind ?? f.name ?? f.fault ?? "fault";
  const why = f.message ?? f.reason ?? f.cause ?? f.detail ?? "";
  const at = f.t_s ?? f.time_s;
  return `${name}${why ? `: ${why}` : ""}${at != null ? ` (t=${fmt(at, 3)} s)` : ""}`;
}

const ms = (s) => (s == null ? null : 1000 * s);

/**
 * The link to the other station (health's `link`, docs/remote.md; absent on one host): a badge
 * with the state, one-way delay, jitter, loss and the peer's safety state, and a table with the
 * clock offset and the last loss. "bad" when the link is lost or the peer is stopped.
 */
export function renderRemoteLink(link) {
  const badgeEl = $("#remote-badge");
  const table = $("#remote-health");
  if (!badgeEl || !table) return;
  badgeEl.hidden = table.hidden = !link;
  if (!link) return;
  const peer = link.peer_safety || {};
  const peerState = peer.estop ? "E-STOP" : peer.state ?? "?";
  const other = link.role === "master" ? "slave" : "master";
  const up = link.state === "up";
  badge(
    "#remote-badge",
    up
      ? `${other} ${peerState} · delay ${fmt(ms(link.delay_s), 0)} ms · jitter ${fmt(ms(link.jitter_s), 1)} ms · loss ${fmt(100 * (link.loss_fraction ?? 0), 1)} %`
      : `link ${String(link.state).toUpperCase()}`,
    !up || peer.estop ? "bad" : peer.state !== "ok" || (link.loss_fraction ?? 0) > 0.05 ? "warn" : "ok",
  );
  const c = link.clock || {};
  const loss = link.last_loss;
  const rows = [
    ["role", link.role],
    ["state", link.state],
    ["peer", link.peer],
    [`${other} safety`, peerState],
    ["delay p50 / p99 (ms)", `${fmt(ms(link.delay?.p50), 1)} / ${fmt(ms(link.delay?.p99), 1)}`],
    ["jitter (ms)", fmt(ms(link.jitter_s), 2)],
    ["loss", `${fmt(100 * (link.loss_fraction ?? 0), 2)} %`],
    ["clock offset (ms)", `${fmt(ms(c.offset_s), 2)} ± ${fmt(ms(c.error_bound_s), 2)}`],
    ["RTT min / p50 (ms)", `${fmt(ms(c.rtt_min_s), 1)} / ${fmt(ms(c.rtt_p50_s), 1)}`],
    ["watchdog (s)", link.watchdog_s],
    ["sessions / losses", `${link.sessions ?? 0} / ${link.losses ?? 0}`],
    [
      "last loss",
      loss
        ? `${loss.reason} · detected +${fmt(loss.detected_after_s, 3)} s · drive off +${fmt(loss.drive_off_after_s, 3)} s`
        : "none",
    ],
  ];
  table.replaceChildren(
    el("tr", {}, el("th", {}, "remote link"), el("th", {}, "")),
    ...rows.map(([k, v]) => el("tr", {}, el("td", {}, k), el("td", {}, fmt(v, 1)))),
  );
}
