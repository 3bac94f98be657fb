/**
 * The control panels: coupling scheme and gains, neutral setpoint, safety limits, and (in
 * simulation) touch/release of a material at a temperature. Every change is sent to the server
 * and its answer shown under the form — a 422 names the refused field and outlines its input.
 */
import { api, get, post } from "../lib/api.js";
import { $, el, showAnswer } from "../lib/dom.js";
import { EP } from "../lib/endpoints.js";

const SCHEMES = ["none", "flux-flux", "flux-temperature", "temperature-temperature", "temperature-flux"];

function numberInputs(container, values, prefix = "") {
  container.replaceChildren(
    ...Object.entries(values || {})
      .filter(([, v]) => typeof v === "number" || v === null)
      .map(([k, v]) =>
        el("label", {}, k, el("input", { type: "number", step: "any", name: prefix + k, value: v ?? "" })),
      ),
  );
}

function readNumbers(container) {
  const out = {};
  for (const i of container.querySelectorAll("input[type=number]")) {
    if (i.value === "") continue;
    out[i.name] = Number(i.value);
  }
  return out;
}

async function loadControl() {
  const c = await get(EP.control);
  const coupling = c.coupling ?? {};
  const scheme = typeof coupling === "string" ? coupling : coupling.scheme ?? c.scheme;
  const schemes = c.schemes ?? c.couplings ?? SCHEMES;
  const sel = $("#scheme");
  sel.replaceChildren(...schemes.map((s) => el("option", { value: s, selected: s === scheme }, s)));
  numberInputs($("#gains"), coupling.gains ?? c.gains ?? {});
  const neutral = c.neutral_c ?? coupling.neutral_c;
  if (neutral != null) $("#neutral-c").value = neutral;
  numberInputs($("#limits"), c.limits ?? {});
  return c;
}

async function loadMaterials() {
  let names = [];
  try {
    const m = await get(EP.materials);
    names = Array.isArray(m) ? m.map((x) => (typeof x === "string" ? x : x.name)) : Object.keys(m.materials ?? m);
  } catch {
    names = ["copper", "aluminum", "stainless_steel", "glass", "nylon", "pmma", "oak", "cork"];
  }
  $("#material").replaceChildren(...names.map((n) => el("option", { value: n }, n)));
}

export function initControls() {
  loadControl().catch((err) => showAnswer($("#coupling-answer"), err));
  loadMaterials();

  $("#coupling-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const form = ev.currentTarget;
    const body = { scheme: $("#scheme").value, gains: readNumbers($("#gains")) };
    try {
      const r = await api("PUT", EP.coupling, body);
      showAnswer($("#coupling-answer"), `coupling ${r?.scheme ?? body.scheme} accepted`, form);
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
      showAnswer($("#coupling-answer"), `neutral ${r?.neutral_c ?? neutral_c} °C accepted`, form);
    } catch (err) {
      showAnswer($("#coupling-answer"), err, form);
    }
  });

  $("#limits-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const form = ev.currentTarget;
    try {
      await api("PUT", EP.limits, readNumbers($("#limits")));
      showAnswer($("#limits-answer"), "limits accepted", form);
      await loadControl();
    } catch (err) {
      showAnswer($("#limits-answer"), err, form);
    }
  });

  $("#touch-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const form = ev.currentTarget;
    const body = { material: $("#material").value, object_temp_c: Number($("#object-temp").value) };
    try {
      await post(EP.touch, body);
      showAnswer($("#touch-answer"), `touching ${body.material} at ${body.object_temp_c} °C`, form);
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
      const ok = r?.ok ?? r?.reset ?? true;
      showAnswer($("#safety-answer"), ok ? "reset: faults cleared" : new Error("reset refused: condition still present"));
    } catch (err) {
      showAnswer($("#safety-answer"), err);
    }
  });
}
