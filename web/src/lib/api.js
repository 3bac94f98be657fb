/**
 * The console's only way to the server: its documented REST API (docs/api.md).
 *
 * Requests go to the same origin with the login cookie. Errors become ApiError with the
 * server's own words: FastAPI's 422 `detail` list is turned into "field: message" lines
 * so the experimenter sees which field was refused and why.
 */
export class ApiError extends Error {
  /**
   * @param {number} status HTTP status
   * @param {string} message human-readable summary
   * @param {{field: string, msg: string}[]} fields per-field problems (422)
   * @param {unknown} body the parsed response body
   */
  constructor(status, message, fields = [], body = null) {
    super(message);
    this.status = status;
    this.fields = fields;
    this.body = body;
  }
}

/** Turn a FastAPI error body into (summary, per-field list). */
export function describeError(status, body) {
  const fields = [];
  let summary = `HTTP ${status}`;
  const detail = body && typeof body === "object" ? body.detail : body;
  if (Array.isArray(detail)) {
    for (const d of detail) {
      const loc = Array.isArray(d.loc) ? d.loc.filter((p) => p !== "body" && p !== "query") : [];
      fields.push({ field: loc.join(".") || "(request)", msg: String(d.msg ?? d.message ?? "") });
    }
    summary = fields.map((f) => `${f.field}: ${f.msg}`).join("; ");
  } else if (typeof detail === "string") {
    summary = detail;
  } else if (detail && typeof detail === "object") {
    if (detail.field) fields.push({ field: String(detail.field), msg: String(detail.msg ?? detail.message ?? "") });
    summary = detail.message || detail.msg || JSON.stringify(detail);
    if (detail.field) summary = `${detail.field}: ${summary}`;
  } else if (typeof body === "string" && body) {
    summary = body.slice(0, 200);
  }
  return { summary: `${status} ${summary}`, fields };
}

/**
 * fetch a JSON endpoint; throws ApiError on a non-2xx answer.
 * @param {string} method
 * @param {string} path e.g. "/api/control/coupling"
 * @param {unknown} [body] sent as JSON
 */
export async function api(method, path, body) {
  const init = { method, credentials: "same-origin", headers: { Accept: "application/json" } };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  let res;
  try {
    res = await fetch(path, init);
  } catch (err) {
    throw new ApiError(0, `network error: ${err.message}`);
  }
  const text = await res.text();
  let parsed = null;
  if (text) {
    try {
      parsed = JSON.parse(text);
    } catch {
      parsed = text;
    }
  }
  if (!res.ok) {
    if (res.status === 401 && !path.startsWith("/api/subject")) {
      window.dispatchEvent(new CustomEvent("teletherm:unauthorized"));
    }
    const { summary, fields } = describeError(res.status, parsed);
    throw new ApiError(res.status, summary, fields, parsed);
  }
  return parsed;
}

export const get = (path) => api("GET", path);
export const post = (path, body) => api("POST", path, body ?? {});
export const put = (path, body) => api("PUT", path, body ?? {});
export const patch = (path, body) => api("PATCH", path, body ?? {});
export const del = (path) => api("DELETE", path);

/** ws:// or wss:// URL for a path on this origin. */
export function wsUrl(path) {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  return `${proto}//${location.host}${path}`;
}
