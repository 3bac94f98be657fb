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

const state = { code: null, token: null, prompt: null, answer: null, shownAt: 0, busy: false, pollTimer: 0, ws: null };

async function call(method, path, body) {
  const headers = { Accept: "application/json" };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (state.token) headers.Authorization = `Bearer ${state.token}`;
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
  code = String(code).trim().toUpperCase();
  try {
    const r = await call("POST", SUBJECT.join, { code });
    state.code = code;
    state.token = r?.token ?? r?.subject_token ?? null;
    sessionStorage.setItem("teletherm-subject", JSON.stringify({ code, token: state.token }));
    show("wait");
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
function render(prompt) {
  if (!prompt || prompt.state === "waiting" || !prompt.prompt_id) {
    state.prompt = null;
    $("wait-text").textContent = prompt?.message || "Please wait…";
    show(prompt?.state === "finished" ? "done" : "wait");
    return;
  }
  if (state.prompt && state.prompt.prompt_id === prompt.prompt_id) return; // same question
  state.prompt = prompt;
  state.answer = null;
  state.shownAt = performance.now();
  $("prompt").textContent = prompt.text ?? prompt.question ?? "";
  $("choices").replaceChildren(
    ...(prompt.choices ?? []).map((c, i) => choiceButton(c, i, () => choose(c))),
  );
  const conf = prompt.confidence;
  $("confidence").hidden = true;
  $("confidence-choices").replaceChildren(
    ...(conf ? confidenceLevels(conf) : []).map((c, i) => choiceButton(c, i, () => rate(c.value))),
  );
  show("ask");
}

function confidenceLevels(conf) {
  const n = typeof conf === "object" && conf.levels ? conf.levels : 5;
  const labels = typeof conf === "object" && Array.isArray(conf.labels) ? conf.labels : null;
  return Array.from({ length: n }, (_, i) => ({ value: i + 1, label: labels?.[i] ?? String(i + 1) }));
}

function choiceButton(c, i, onClick) {
  const label = typeof c === "string" ? c : c.label ?? String(c.value);
  const b = document.createElement("button");
  b.type = "button";
  b.dataset.index = String(i);
  b.append(label);
  const k = document.createElement("span");
  k.className = "key";
  k.textContent = `key ${i + 1}`;
  b.append(k);
  b.addEventListener("click", onClick);
  return b;
}

function choiceValue(c) {
  return typeof c === "string" ? c : c.value ?? c.label;
}

function choose(c) {
  if (!state.prompt || state.busy) return;
  state.answer = { choice: choiceValue(c), client_rt_s: (performance.now() - state.shownAt) / 1000 };
  for (const b of $("choices").children) b.classList.toggle("chosen", b.textContent.startsWith(typeof c === "string" ? c : c.label ?? ""));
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
    show("wait");
  } finally {
    state.busy = false;
  }
}

window.addEventListener("keydown", (ev) => {
  if ($("ask").hidden) return;
  const n = Number.parseInt(ev.key, 10);
  if (!Number.isInteger(n) || n < 1) return;
  const box = $("confidence").hidden ? $("choices") : $("confidence-choices");
  const b = box.children[n - 1];
  if (b) {
    ev.preventDefault();
    b.click();
  }
});

// ---- listening: the subject websocket, with polling as the fallback ----------------------
function listen() {
  clearInterval(state.pollTimer);
  const poll = async () => {
    try {
      render(await call("GET", SUBJECT.prompt(state.code)));
    } catch (err) {
      if (err.status === 404 || err.status === 401) {
        show("join");
      }
    }
  };
  poll();
  state.pollTimer = setInterval(poll, 500);
}

const remembered = JSON.parse(sessionStorage.getItem("teletherm-subject") || "null");
const urlCode = codeFromUrl();
if (urlCode) join(urlCode);
else if (remembered?.code) join(remembered.code);
else show("join");
