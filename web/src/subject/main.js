/**
 * The subject's answer page. It shows only the prompt, the answer choices and, when the
 * protocol asks, a confidence rating. It never asks for telemetry and never receives the
 * stimulus: the server's subject endpoints give it the prompt text and choice labels only
 * (docs/api.md); nothing here knows a material, a temperature or a flux.
 *
 * Joined by code: /s/<code> (from the QR code) or /subject, which asks for the code.
 */
import "./subject.css";
import { describeError } from "../lib/api.js";
import { SUBJECT } from "./endpoints.js";

const $ = (id) => document.getElementById(id);
const screens = ["join", "wait", "ask", "done"];
function show(name) {
  for (const s of screens) $(s).hidden = s !== name;
}

const state = { code: null, prompt: null, answer: null, shownAt: 0, busy: false, version: -1, epoch: 0 };

async function call(method, path, body) {
  const headers = { Accept: "application/json" };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const res = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body), credentials: "same-origin" });
  const text = await res.text();
  let parsed = null;
  try {
    parsed = text ? JSON.parse(text) : null;
  } catch {
    parsed = text;
  }
  if (!res.ok) {
    const err = new Error(describeError(res.status, parsed).summary);
    err.status = res.status;
    throw err;
  }
  return parsed;
}

// ---- joining --------------------------------------------------------------------------
function codeFromUrl() {
  const m = location.pathname.match(/^\/s\/([^/]+)/);
  if (m) return decodeURIComponent(m[1]);
  return new URLSearchParams(location.search).get("code");
}

async function join(code) {
  code = String(code).trim().toUpperCase().replace(/[\s-]/g, "");
  try {
    const first = await call("GET", SUBJECT.current(code));
    state.code = code;
    sessionStorage.setItem("teletherm-subject", JSON.stringify({ code }));
    if (location.pathname !== `/s/${code}`) history.replaceState(null, "", `/s/${code}`);
    render(first);
    if (state.prompt == null && first?.type !== "done") show("wait");
    listen();
  } catch (err) {
    show("join");
    const e = $("join-error");
    e.hidden = false;
    e.textContent = err.status === 404 ? "That code is not known. Please check it with the experimenter." : err.message;
  }
}

$("join-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  join($("code").value);
});

// ---- prompts --------------------------------------------------------------------------
/**
 * The subject channel's message (server/experiments/hub.py): {type: "prompt", prompt_id,
 * question, choices: [{value, label}], confidence: {min, max, min_label, max_label} | null,
 * trial_number, version} | {type: "wait" | "done", message, version}.
 */
function render(msg) {
  if (!msg) return;
  state.version = msg.version ?? state.version;
  if (msg.type === "done") {
    state.prompt = null;
    show("done");
    return;
  }
  if (msg.type !== "prompt" || !msg.prompt_id) {
    state.prompt = null;
    $("wait-text").textContent = "Please wait…";
    show("wait");
    return;
  }
  if (state.prompt && state.prompt.prompt_id === msg.prompt_id) return; // same question
  state.prompt = msg;
  state.answer = null;
  state.shownAt = performance.now();
  $("prompt").textContent = msg.question ?? "";
  $("choices").replaceChildren(...(msg.choices ?? []).map((c, i) => choiceButton(c.label, i, () => choose(c, i))));
  $("confidence").hidden = true;
  $("confidence-choices").replaceChildren(
    ...(msg.confidence ? confidenceLevels(msg.confidence) : []).map((c, i) => choiceButton(c.label, i, () => rate(c.value))),
  );
  show("ask");
}

function confidenceLevels(conf) {
  const lo = Number.isInteger(conf.min) ? conf.min : 1;
  const hi = Number.isInteger(conf.max) ? conf.max : 4;
  const out = [];
  for (let v = lo; v <= hi; v++) {
    let label = String(v);
    if (v === lo && conf.min_label) label = `${v} ${conf.min_label}`;
    if (v === hi && conf.max_label) label = `${v} ${conf.max_label}`;
    out.push({ value: v, label });
  }
  return out;
}

function choiceButton(label, i, onClick) {
  const b = document.createElement("button");
  b.type = "button";
  b.dataset.index = String(i);
  b.append(String(label));
  const k = document.createElement("span");
  k.className = "key";
  k.textContent = `key ${i + 1}`;
  b.append(k);
  b.addEventListener("click", onClick);
  return b;
}

function choose(c, i) {
  if (!state.prompt || state.busy) return;
  // Reaction time on this page's clock: prompt shown -> choice made (the server keeps its own).
  state.answer = { answer: c.value, reaction_time_s: (performance.now() - state.shownAt) / 1000 };
  for (const b of $("choices").children) b.classList.toggle("chosen", b.dataset.index === String(i));
  if (state.prompt.confidence) {
    $("confidence").hidden = false;
    return;
  }
  submit();
}

function rate(value) {
  if (!state.answer) return;
  state.answer.confidence = value;
  submit();
}

async function submit() {
  const p = state.prompt;
  if (!p || state.busy) return;
  state.busy = true;
  try {
    await call("POST", SUBJECT.answer(state.code), { prompt_id: p.prompt_id, ...state.answer });
    state.prompt = null;
    $("wait-text").textContent = "Thank you. Please wait…";
    show("wait");
  } catch (err) {
    $("wait-text").textContent = `Your answer was not taken (${err.message}). Please tell the experimenter.`;
    state.prompt = null;
    show("wait");
  } finally {
    state.busy = false;
  }
}

window.addEventListener("keydown", (ev) => {
  if ($("ask").hidden) return;
  const n = Number.parseInt(ev.key, 10);
  if (!Number.isInteger(n) || n < 1 || ev.ctrlKey || ev.altKey || ev.metaKey) return;
  const box = $("confidence").hidden ? $("choices") : $("confidence-choices");
  const b = box.children[n - 1];
  if (b) {
    ev.preventDefault();
    b.click();
  }
});

// ---- listening: long-poll the subject channel (?after=version answers when it changes) ----
async function listen() {
  const epoch = (state.epoch = (state.epoch ?? 0) + 1);
  while (epoch === state.epoch) {
    const t0 = performance.now();
    try {
      const msg = await call("GET", SUBJECT.next(state.code, Math.max(0, state.version ?? 0)));
      render(msg);
      if (msg?.type === "done") return;
    } catch (err) {
      if (err.status === 404 || err.status === 401 || err.status === 403) {
        sessionStorage.removeItem("teletherm-subject");
        show("join");
        const e = $("join-error");
        e.hidden = false;
        e.textContent = "This session is over or the code has expired.";
        return;
      }
      await new Promise((r) => setTimeout(r, 1000));
    }
    // A server that answers at once (no long-poll) is asked again a little later.
    const spent = performance.now() - t0;
    if (spent < 250) await new Promise((r) => setTimeout(r, 250 - spent));
  }
}

const remembered = JSON.parse(sessionStorage.getItem("teletherm-subject") || "null");
const urlCode = codeFromUrl();
if (urlCode) join(urlCode);
else if (remembered?.code) join(remembered.code);
else show("join");
