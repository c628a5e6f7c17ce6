// Talking to the dashboard API: JSON, the session cookie, the CSRF header, readable errors.
import { T, num } from "./messages.js";

let csrf = null;

export function setCsrf(token) { csrf = token; }

export class ApiError extends Error {
  constructor(status, detail) {
    super(describe(status, detail));
    this.status = status;
    this.detail = detail;
    this.problems = (detail && typeof detail === "object" && Array.isArray(detail.problems)) ? detail.problems : [];
  }
}

function describe(status, detail) {
  if (typeof detail === "string") return detail;
  if (detail && Array.isArray(detail.problems) && detail.problems.length) return detail.problems.map((p) => problemText(p)).join("; ");
  if (detail && typeof detail.message === "string") return detail.message;
  return T.errors[status] || T.errors.status(status);
}

/**
 * One refused field in the therapist's words and language: "kᵢ in state 3 must be at most 10 Nm/deg;
 * you entered 500" when the field is a gain of the schedule (`describeField`), else the server's message.
 */
export function problemText(p, describeField = null) {
  const m = /^(<=|>=|<|>) (-?[\d.]+(?:e[+-]?\d+)?)$/.exec(p.bound || "");
  const field = describeField ? describeField(p.field) : null;
  if (m && field) {
    const entered = typeof p.value === "number" ? num(p.value) : null;
    return T.outOfRange(field.what, T.mustBe[m[1]], num(Number(m[2])), field.unit, entered);
  }
  return p.message;
}

export async function api(method, path, body, headers = {}) {
  const h = { Accept: "application/json", ...headers };
  if (body !== undefined) h["Content-Type"] = "application/json";
  if (method !== "GET" && csrf) h["X-CSRF-Token"] = csrf;
  let res;
  try {
    res = await fetch(path, { method, headers: h, body: body === undefined ? undefined : JSON.stringify(body),
                              credentials: "same-origin" });
  } catch {
    throw new ApiError(0, T.errors.network);
  }
  let data = null;
  try { data = await res.json(); } catch { data = null; }
  if (!res.ok) throw new ApiError(res.status, data ? data.detail : null);
  return { data, headers: res.headers };
}
