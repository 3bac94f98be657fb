/** Small DOM helpers shared by the pages (no framework). */

export const $ = (sel, root = document) => root.querySelector(sel);
export const $$ = (sel, root = document) => [...root.querySelectorAll(sel)];

/**
 * Create an element: el("td", {class: "x", dataset: {id: 1}}, "text", child).
 * Text is always set as text (never parsed as HTML).
 */
export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") e.className = v;
    else if (k === "dataset") Object.assign(e.dataset, v);
    else if (k.startsWith("on") && typeof v === "function") e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return e;
}

/**
 * Show the server's answer under a form: ok (green) or the error (red). For a 422 the
 * offending inputs (matched by name) are outlined.
 */
export function showAnswer(target, result, form) {
  if (form) for (const i of form.querySelectorAll(".field-error")) i.classList.remove("field-error");
  if (result instanceof Error) {
    target.className = "answer err";
    target.textContent = result.message;
    if (form && result.fields) {
      for (const f of result.fields) {
        const leaf = String(f.field).split(".").pop();
        const input = form.querySelector(`[name="${CSS.escape(leaf)}"]`);
        if (input) input.classList.add("field-error");
      }
    }
  } else {
    target.className = "answer ok";
    target.textContent = typeof result === "string" ? result : "accepted";
  }
}

/** A status badge: its text and its level, the class "ok", "warn" or "bad". */
export function badge(sel, text, level) {
  const b = $(sel);
  b.textContent = text;
  b.className = `badge ${level}`;
}

let toastTimer = 0;
export function toast(msg, ms = 2500) {
  const t = document.getElementById("toast");
  if (!t) return;
  t.textContent = msg;
  t.hidden = false;
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => (t.hidden = true), ms);
}

export function fmt(v, digits = 2) {
  if (v === null || v === undefined || Number.isNaN(v)) return "–";
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toFixed(digits);
  return String(v);
}
