/**
 * What the experimenter tells the identifier of the objects, in the identification panel
 * (issue 9; the server side is docs/api.md "Object temperature and the lab's library").
 *
 * "Objects at [__] °C ± [__] K  [Declare] [Forget]": the contact transient fixes e·(T_face − T0)
 * far better than e and T0 apart, so a declared object temperature (a conditioned object, the
 * logged room temperature) becomes the identifier's prior of T0 from the next contact on. A
 * running session's trials declare their own stimuli's temperatures and clear them at each
 * withdraw (the last declaration wins): the line under the form is refreshed at every contact,
 * so it always says what the next contact will use.
 *
 * "Object library": the candidates the identifier names (the handbook catalogue, or the lab's own
 * measured objects). "Add last object" makes the last identified contact a lab object (name,
 * group): the server takes that event's effusivity estimate, and refuses one made without a
 * declared temperature or looser than 5 % — its sentence is shown as it comes. Deleting the last
 * lab object goes back to the handbook.
 *
 * Experimenter only: the subject page never loads this module.
 */
import { api, get, post } from "../lib/api.js";
import { $, el, fmt, showAnswer } from "../lib/dom.js";
import { EP } from "../lib/endpoints.js";

const E_UNIT = "W s½ m⁻² K⁻¹";
const label = (name) => String(name ?? "?").replaceAll("_", " ");
/** A fixed number of decimals (fmt() writes an integral 12.0 as "12"). */
const fixed = (x, digits) => (x == null || !Number.isFinite(Number(x)) ? "–" : Number(x).toFixed(digits));

/** The declaration line, and the form's inputs when the experimenter is not editing them. */
function renderDeclaration(d) {
  const line = $("#decl-state");
  if (!line) return;
  line.dataset.declared = String(Boolean(d.declared));
  line.dataset.temp = d.declared ? String(d.temp_c) : "";
  line.textContent = d.declared
    ? `declared: objects at ${fixed(d.temp_c, 1)} ± ${fixed(d.sd_c, 2)} °C (T0 prior, from the next contact)`
    : "not declared: e and T0 are estimated together (looser)";
  const form = $("#decl-form");
  if (d.declared && form && !form.contains(document.activeElement)) {
    $("#decl-temp").value = d.temp_c;
    $("#decl-sd").value = d.sd_c;
  }
}

export async function refreshDeclaration() {
  try {
    renderDeclaration(await get(EP.objectTemp));
  } catch (err) {
    showAnswer($("#decl-answer"), err);
  }
}

/**
 * Declare `temp_c` ± `sd_c` to the identifier (PUT); resolves to the server's state, throws its
 * ApiError (a 422 names temp_c or sd_c). Used by the form and by the simulator's touch control.
 */
export async function declareTemperature(temp_c, sd_c) {
  const body = { temp_c };
  if (sd_c !== undefined && sd_c !== null && !Number.isNaN(sd_c)) body.sd_c = sd_c;
  const d = await api("PUT", EP.objectTemp, body);
  renderDeclaration(d);
  return d;
}

/** The uncertainty the simulator's touch control declares with: the form's, else the default. */
export function declaredSd() {
  const raw = $("#decl-sd")?.value?.trim();
  return raw ? Number(raw) : undefined;
}

function renderLibrary(lib) {
  const lab = lib.source === "lab";
  $("#lib-box").dataset.source = lib.source;
  $("#lib-status").textContent = `· ${lab ? "lab" : "handbook"}, ${lib.candidates.length} objects`;
  $("#lib-error").textContent = lib.error ? `library file unusable (ignored): ${lib.error}` : "";
  $("#lib-list").replaceChildren(
    ...lib.candidates.map((c) =>
      el(
        "li",
        { dataset: { name: c.name, group: c.group } },
        el("span", {}, `${c.name} · ${label(c.group)} · e ${fmt(c.effusivity, 0)} ± ${fmt(100 * c.rel_sd, 0)} %`),
        lab ? el("button", { type: "button", class: "lib-del", "data-name": c.name, title: `remove ${c.name}` }, "delete") : null,
      ),
    ),
  );
}

async function refreshLibrary() {
  try {
    renderLibrary(await get(EP.library));
  } catch (err) {
    showAnswer($("#lib-answer"), err);
  }
}

export function initObjects() {
  const declForm = $("#decl-form");
  if (!declForm) return;
  const declAnswer = $("#decl-answer");
  declForm.addEventListener("submit", async (e) => {
    e.preventDefault();
    const raw = $("#decl-temp").value.trim();
    try {
      const d = await declareTemperature(raw === "" ? null : Number(raw), declaredSd());
      showAnswer(declAnswer, `declared ${fixed(d.temp_c, 1)} ± ${fixed(d.sd_c, 2)} °C`, declForm);
    } catch (err) {
      showAnswer(declAnswer, err, declForm);
    }
  });
  $("#decl-forget").addEventListener("click", async () => {
    try {
      renderDeclaration(await api("DELETE", EP.objectTemp));
      showAnswer(declAnswer, "forgotten: the object temperature is unknown again", declForm);
    } catch (err) {
      showAnswer(declAnswer, err, declForm);
    }
  });
  // The session runner declares each stimulus's temperature and clears it at the withdraw.
  document.addEventListener("teletherm:event", (e) => {
    const ev = e.detail || {};
    if (ev.type === "event" && ev.event === "contact") refreshDeclaration();
  });

  const libForm = $("#lib-form");
  const libAnswer = $("#lib-answer");
  libForm.addEventListener("submit", async (e) => {
    e.preventDefault();
    const body = { name: $("#lib-name").value.trim(), group: $("#lib-group").value };
    try {
      const r = await post(EP.library, body);
      renderLibrary(r);
      const a = r.added;
      showAnswer(libAnswer, `added ${a.name}: e ${fmt(a.effusivity, 0)} ${E_UNIT} ± ${fmt(100 * a.rel_sd, 1)} %`, libForm);
    } catch (err) {
      showAnswer(libAnswer, err, libForm);
    }
  });
  $("#lib-list").addEventListener("click", async (e) => {
    const btn = e.target.closest("button.lib-del");
    if (!btn) return;
    try {
      const r = await api("DELETE", EP.libraryObject(btn.dataset.name));
      renderLibrary(r);
      showAnswer(libAnswer, `deleted ${r.deleted}${r.source === "handbook" ? ": back to the handbook catalogue" : ""}`);
    } catch (err) {
      showAnswer(libAnswer, err);
    }
  });
  $("#lib-box").addEventListener("toggle", () => $("#lib-box").open && refreshLibrary());

  refreshDeclaration();
  refreshLibrary();
}
