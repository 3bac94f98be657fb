/**
 * The material identification panel, beside the live plots (issue 9, docs/identification.md).
 *
 * On each contact the server sends, on the experimenter's /ws/telemetry only, one frame
 *   {type: "identification", candidates: [{name, group, probability, effusivity}...] (best first,
 *    "unknown" among them), best, group, group_probability, effusivity, effusivity_low,
 *    effusivity_high, uncertainty (sd(e)/e), object_temp_c, after_s, contact_t_s, lookalikes,
 *    object_temp_declared_c, object_temp_declared_sd_c, contrast_k, decided_at_deadline, budget}
 * (docs/interfaces.md "Material identification"). This panel shows the top candidates as
 * probability bars, the effusivity estimate with its uncertainty, and how long after contact the
 * decision came (and whether the server's deadline made it: decided.js); "unknown" when nothing in the library fits; the look-alikes (candidates this
 * contact cannot tell from the best: "cannot tell apart from: oak, PVC"); and whether the
 * object's temperature was declared (the prior of T0) or unknown (then e and T0 trade off, and
 * the estimate is looser). The subject's page never loads this module and never opens the
 * telemetry socket.
 *
 * A `contact` event (`{type: "event", event: "contact", contact: true}`) clears the panel to
 * "identifying…" so an old answer is never mistaken for the current contact's.
 *
 * Below it, the object temperature declaration and the object library (objects.js), and
 * "Calibrate station" (calibrate.js): label contacts with known objects, fit, save.
 */
import { $, el, fmt } from "../lib/dom.js";
import { initCalibration } from "./calibrate.js";
import { decidedText } from "./decided.js";
import { initObjects } from "./objects.js";

/** Candidates shown as bars (the server sends at most 6). */
const TOP_N = 5;
/** Earlier decisions kept in the one-line history. */
const HISTORY_N = 6;
const E_UNIT = "W s½ m⁻² K⁻¹";

const label = (name) => String(name ?? "?").replaceAll("_", " ");
const pct = (p) => `${fmt(100 * Number(p ?? 0), 0)} %`;

/** A bar's fill, sized through the CSSOM (the page's CSP allows no inline style attribute). */
function fill(p) {
  const f = el("span", { class: "id-fill" });
  f.style.width = `${Math.max(0, Math.min(100, 100 * Number(p ?? 0)))}%`;
  return f;
}

/** The bars of the top candidates, best first. */
function bars(candidates) {
  return el(
    "ul",
    { class: "id-bars", "data-testid": "id-candidates" },
    ...(candidates || []).slice(0, TOP_N).map((c) =>
      el(
        "li",
        { dataset: { name: c.name, probability: c.probability }, class: c.name === "unknown" ? "unknown" : "" },
        el("span", { class: "id-name", title: c.group ?? "" }, label(c.name)),
        el(
          "span",
          { class: "id-bar" },
          fill(c.probability),
        ),
        el("span", { class: "id-p mono" }, pct(c.probability)),
      ),
    ),
  );
}

/** "e = 1234 ± 56 W s½ m⁻² K⁻¹ (1180–1290)", or why there is no estimate. */
function effusivityLine(ev) {
  if (ev.effusivity == null) return "effusivity: no estimate (the transient could not be fitted)";
  const e = Number(ev.effusivity);
  const sd = ev.uncertainty != null ? e * Number(ev.uncertainty) : null;
  const range = ev.effusivity_low != null && ev.effusivity_high != null ? ` (${fmt(ev.effusivity_low, 0)}–${fmt(ev.effusivity_high, 0)})` : "";
  return `e = ${fmt(e, 0)}${sd != null ? ` ± ${fmt(sd, 0)}` : ""} ${E_UNIT}${range}`;
}

/** "cannot tell apart from: oak, PVC", or nothing when the best stands alone. */
function lookalikesLine(ev) {
  const names = (ev.lookalikes || []).map(label);
  return el("div", { class: "id-lookalikes", "data-testid": "id-lookalikes", dataset: { names: (ev.lookalikes || []).join(",") } }, names.length ? `cannot tell apart from: ${names.join(", ")}` : "");
}

/** Which prior of the object's temperature (T0) this contact was identified with. */
function t0Line(ev) {
  const declared = ev.object_temp_declared_c != null;
  return el(
    "div",
    { class: declared ? "mono" : "mono muted", "data-testid": "id-t0", dataset: { declared: String(declared) } },
    declared
      ? `T0 declared ${Number(ev.object_temp_declared_c).toFixed(1)} ± ${Number(ev.object_temp_declared_sd_c).toFixed(1)} °C`
      : "object temperature unknown: e and T0 trade off",
  );
}

export function renderIdentification(root, ev) {
  const unknown = ev.best === "unknown";
  const top = (ev.candidates || [])[0];
  const headline = unknown
    ? el("b", { class: "id-best unknown", "data-testid": "id-best" }, "unknown: nothing in the library fits")
    : el("b", { class: "id-best", "data-testid": "id-best" }, `${label(ev.best)} ${top ? pct(top.probability) : ""}`);
  const group = ev.group && !unknown ? el("span", { class: "muted" }, ` · ${label(ev.group)} ${pct(ev.group_probability)}`) : null;
  root.replaceChildren(
    el("div", { class: "id-head" }, headline, group),
    bars(ev.candidates),
    el("div", { class: "mono", "data-testid": "id-effusivity" }, effusivityLine(ev)),
    unknown ? null : lookalikesLine(ev),
    t0Line(ev),
    el(
      "div",
      { class: "muted mono", "data-testid": "id-after" },
      decidedText(ev),
      ev.object_temp_c != null ? ` · object ≈ ${fmt(ev.object_temp_c, 1)} °C` : "",
      // The finger-object difference that drove the transient (under ~5 K little can be told).
      ev.contrast_k != null ? ` · contrast ${fmt(ev.contrast_k, 1)} K` : "",
    ),
  );
  root.dataset.state = "decided";
  root.dataset.best = ev.best ?? "";
}

/**
 * A decision can arrive after the NEXT contact has begun (short stimulus intervals: it comes up
 * to ~1 s after its own contact). Its `contact_t_s` and the contact event's `t_s` are on the
 * same clock (the samples' t_s), so such a late frame goes to the history only, never over the
 * current contact's "identifying…".
 */
const SAME_CONTACT_S = 0.05;
/** After a release, how long a decision may still take to arrive (worker lag included). */
const UNDECIDED_AFTER_MS = 1500;

export function initIdentification() {
  const root = $("#id-body");
  const history = [];
  let contactT = -Infinity;
  let undecided = null;
  if (!root) return;
  initObjects();
  initCalibration();
  document.addEventListener("teletherm:event", (e) => {
    const ev = e.detail || {};
    if (ev.type === "identification") {
      const stale = Number(ev.contact_t_s) < contactT - SAME_CONTACT_S;
      const name = ev.best === "unknown" ? "unknown" : label(ev.best);
      if (!stale) renderIdentification(root, ev);
      history.unshift(name);
      history.length = Math.min(history.length, HISTORY_N);
      $("#id-history").textContent = `recent: ${history.join(" · ")}`;
    } else if (ev.type === "event" && ev.event === "contact" && ev.contact) {
      clearTimeout(undecided);
      if (Number.isFinite(Number(ev.t_s))) contactT = Number(ev.t_s);
      root.dataset.state = "identifying";
      root.dataset.best = "";
      root.replaceChildren(el("span", { class: "muted" }, "contact: identifying…"));
    } else if (ev.type === "event" && ev.event === "contact" && ev.contact === false) {
      // The server drops a contact too short to fit (under the estimator's minimum window)
      // without a frame: say so rather than "identifying…" for ever.
      clearTimeout(undecided);
      undecided = setTimeout(() => {
        if (root.dataset.state !== "identifying") return;
        root.dataset.state = "undecided";
        root.replaceChildren(el("span", { class: "muted" }, "no decision for the last contact (too short to fit)"));
      }, UNDECIDED_AFTER_MS);
    }
  });
}
