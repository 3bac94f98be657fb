/**
 * The control panels: coupling scheme and gains, neutral setpoint, safety limits, and (in
 * simulation) touch/release of a material at a temperature. Every change is sent to the server
 * and its answer shown under the form — a 422 names the refused field and outlines its input.
 *
 * The touch form's "declare this temperature to the identifier" (on by default) PUTs the object's
 * temperature as the identifier's T0 prior before touching (objects.js), as a lab that conditions
 * its objects would; unticked, the identifier's declaration is left as it is.
 */
import { api, get, post } from "../lib/api.js";
import { $, el, showAnswer } from "../lib/dom.js";
import { EP } from "../lib/endpoints.js";
import { declaredSd, declareTemperature } from "./objects.js";


/** Gains arrive per loop: {master_temp: {kp, ki, kd, tau_d_s}, ...}; inputs are named loop.gain. */
function gainInputs(container, gains) {
  const rows = [];
  for (const [loop, values] of Object.entries(gains || {})) {
    if (!values || typeof values !== "object") continue;
    for (const [k, v] of Object.entries(values)) {
      if (typeof v !== "number") continue;
      rows.push(el("label", {}, `${loop} ${k}`, el("input", { type: "number", step: "any", name: `${loop}.${k}`, value: v })));
    }
  }
  container.replaceChildren(...rows);
}

function readGains(container) {
  const out = {};
  for (const i of container.querySelectorAll("input[type=number]")) {
    if (i.value === "") continue;
    const [loop, k] = i.name.split(".");
    (out[loop] ||= {})[k] = Number(i.value);
  }
  return out;
}

/**
 * Limits from GET /api/control/limits: {field: {value, unit, min, max, startup_only, doc}}.
 * The allowed range is shown, not enforced by the browser: the server is the judge, and its
 * 422 is what the experimenter must see.
 */
function limitInputs(container, described) {
  container.replaceChildren(
    ...Object.entries(described || {}).map(([k, d]) =>
      el(
        "label",
        { title: `${d.doc ?? ""} (${d.min}..${d.max} ${d.unit})${d.startup_only ? " — start-up only" : ""}` },
        `${k} (${d.unit}) ${d.min}..${d.max}`,
        el("input", { type: "number", step: "any", name: k, value: d.value, disabled: d.startup_only, "data-value": d.value }),
      ),
    ),
  );
}

/** Only the limits the experimenter changed are sent. */
function changedLimits(container) {
  const out = {};
  for (const i of container.querySelectorAll("input[type=number]:not(:disabled)")) {
    if (i.value === "" || Number(i.value) === Number(i.dataset.value)) continue;
    out[i.name] = Number(i.value);
  }
  return out;
}

async function loadControl() {
  const c = await get(EP.control);
  const sel = $("#scheme");
  sel.replaceChildren(...c.couplings.map((s) => el("option", { value: s, selected: s === c.coupling }, s)));
  gainInputs($("#gains"), c.gains);
  if (c.neutral_c != null) $("#neutral-c").value = c.neutral_c;
  return c;
}

async function loadLimits() {
  limitInputs($("#limits"), await get(EP.limits));
}

/** The simulator's catalogue from GET /api/sim/materials (drivers/sim/materials.py), grouped. */
async function loadMaterials() {
  const materials = await get(EP.materials);
  const groups = new Map();
  for (const m of materials) {
    if (!groups.has(m.group)) groups.set(m.group, []);
    groups.get(m.group).push(m);
  }
  $("#material").replaceChildren(
    ...[...groups].map(([group, ms]) =>
      el(
        "optgroup",
        { label: group.replaceAll("_", " ") },
        ...ms.map((m) =>
          el("option", { value: m.name, selected: m.name === "aluminum", title: `e = ${Math.round(m.effusivity)} W s½ m⁻² K⁻¹ (${m.source})` }, m.name),
        ),
      ),
    ),
  );
}

export function initControls() {
  loadControl().catch((err) => showAnswer($("#coupling-answer"), err));
  loadLimits().catch((err) => showAnswer($("#limits-answer"), err));
  loadMaterials().catch((err) => showAnswer($("#touch-answer"), err));
  $("#scheme").addEventListener("change", () => $("#gains").replaceChildren());
  // another card changed the coupling (the tuning card's "Apply"): show what is in force
  document.addEventListener("teletherm:control-changed", () =>
    loadControl().catch((err) => showAnswer($("#coupling-answer"), err)),
  );

  $("#coupling-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const form = ev.currentTarget;
    const gains = readGains($("#gains"));
    const body = { coupling: $("#scheme").value };
    if (Object.keys(gains).length) body.gains = gains;
    try {
      const r = await api("PUT", EP.coupling, body);
      showAnswer($("#coupling-answer"), `coupling ${r?.control?.coupling ?? body.coupling} accepted`, form);
      await loadControl();
    } catch (err) {
      showAnswer($("#coupling-answer"), err, form);
    }
  });

  $("#neutral-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const form = ev.currentTarget;
    const neutral_c = Number($("#neutral-c").value);
    try {
      const r = await api("PUT", EP.neutral, { neutral_c });
      showAnswer($("#coupling-answer"), `neutral ${r?.control?.neutral_c ?? neutral_c} °C accepted`, form);
    } catch (err) {
      showAnswer($("#coupling-answer"), err, form);
    }
  });

  $("#limits-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const form = ev.currentTarget;
    try {
      const changed = changedLimits($("#limits"));
      if (!Object.keys(changed).length) {
        showAnswer($("#limits-answer"), "nothing changed", form);
        return;
      }
      await api("PUT", EP.limits, changed);
      showAnswer($("#limits-answer"), `accepted: ${Object.entries(changed).map(([k, v]) => `${k}=${v}`).join(", ")}`, form);
      await loadLimits();
    } catch (err) {
      showAnswer($("#limits-answer"), err, form);
    }
  });

  $("#touch-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const form = ev.currentTarget;
    const body = { material: $("#material").value, object_temp_c: Number($("#object-temp").value) };
    const declare = $("#touch-declare")?.checked;
    try {
      if (declare) await declareTemperature(body.object_temp_c, declaredSd());
      await post(EP.touch, body);
      showAnswer($("#touch-answer"), `touching ${body.material} at ${body.object_temp_c} °C${declare ? " (declared)" : ""}`, form);
    } catch (err) {
      showAnswer($("#touch-answer"), err, form);
    }
  });

  $("#release-btn").addEventListener("click", async () => {
    try {
      await post(EP.release);
      showAnswer($("#touch-answer"), "released");
    } catch (err) {
      showAnswer($("#touch-answer"), err);
    }
  });

  $("#reset-btn").addEventListener("click", async () => {
    try {
      const r = await post(EP.reset);
      showAnswer($("#safety-answer"), `reset: ${r?.state ?? "cleared"}`);
    } catch (err) {
      showAnswer($("#safety-answer"), err);
    }
  });
}
