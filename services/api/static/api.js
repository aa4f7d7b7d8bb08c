// The API client: relative URLs (the page is served by the API itself, maybe behind a prefix),
// JSON in and out, the optional bearer token from localStorage, errors as ApiError.

const TOKEN_KEY = "motionlearn.token";

export class ApiError extends Error {
  constructor(status, detail, url) {
    super(describe(status, detail));
    this.status = status;
    this.detail = detail;
    this.url = url;
  }

  /** The 422 problems: [{field, msg, loc}] (empty for other errors). */
  get problems() {
    return Array.isArray(this.detail) ? this.detail : [];
  }
}

function describe(status, detail) {
  if (Array.isArray(detail)) {
    return detail.map((d) => (d.field ? `${d.field}: ${d.msg}` : d.msg)).join("; ");
  }
  if (typeof detail === "string") return detail;
  if (status === 0) return "the server cannot be reached";
  return `HTTP ${status}`;
}

export function getToken() {
  try {
    return localStorage.getItem(TOKEN_KEY) || "";
  } catch {
    return "";
  }
}

export function setToken(token) {
  try {
    if (token) localStorage.setItem(TOKEN_KEY, token);
    else localStorage.removeItem(TOKEN_KEY);
  } catch {
    /* storage disabled: the token lasts for this page only */
  }
  memoryToken = token;
}

let memoryToken = null;

function authHeaders() {
  const token = memoryToken ?? getToken();
  return token ? { Authorization: `Bearer ${token}` } : {};
}

const listeners = new Set();
/** fn(error) is called for every 401 (to ask for a token). */
export function onUnauthorized(fn) {
  listeners.add(fn);
}

/**
 * request("experiments", {method, body, headers, signal, raw}) -> parsed JSON
 * (or the Response itself with raw: true, for 304s and downloads).
 */
export async function request(path, { method = "GET", body, headers = {}, signal, raw = false, query } = {}) {
  let url = path;
  if (query) {
    const params = new URLSearchParams();
    for (const [k, v] of Object.entries(query)) if (v !== undefined && v !== null && v !== "") params.set(k, v);
    const qs = params.toString();
    if (qs) url += (url.includes("?") ? "&" : "?") + qs;
  }
  const init = { method, headers: { Accept: "application/json", ...authHeaders(), ...headers }, signal };
  if (body !== undefined) {
    init.body = typeof body === "string" ? body : JSON.stringify(body);
    init.headers["Content-Type"] = "application/json";
  }
  let response;
  try {
    response = await fetch(url, init);
  } catch (exc) {
    if (exc.name === "AbortError") throw exc;
    throw new ApiError(0, null, url);
  }
  if (raw && (response.ok || response.status === 304)) return response;
  if (!response.ok) {
    let detail = null;
    try {
      detail = (await response.json()).detail;
    } catch {
      detail = response.statusText;
    }
    const error = new ApiError(response.status, detail, url);
    if (response.status === 401) for (const fn of listeners) fn(error);
    throw error;
  }
  if (response.status === 204) return null;
  return response.json();
}

export const api = {
  protocols: () => request("protocols"),
  protocol: (name) => request(`protocols/${encodeURIComponent(name)}`),
  health: () => request("healthz"),
  experiments: (query, signal) => request("experiments", { query, signal }),
  experiment: (id) => request(`experiments/${encodeURIComponent(id)}`),
  // PATCH name / tags / notes (only the fields given change); a 422 names the field
  update: (id, fields) => request(`experiments/${encodeURIComponent(id)}`, { method: "PATCH", body: fields }),
  // 2-10 ids: {experiments, differences, rows}
  compare: (ids) => request("compare", { query: { ids: ids.join(",") } }),
  // a metric against a parameter over the experiments' runs: {x, metric, numeric, points, values}; a bad x or
  // metric is a 422 naming it
  across: (ids, x, metric) => request("across", { query: { ids: ids.join(","), x, metric } }),
  // a dry run of a spec: {cells, runs, cpu_seconds, within_limits, problems, ...}; a bad spec is a 422
  estimate: (spec, signal) => request("experiments/estimate", { method: "POST", body: spec, signal }),
  submit: (spec, key) =>
    request("experiments", { method: "POST", body: spec, headers: key ? { "Idempotency-Key": key } : {} }),
  cancel: (id) => request(`experiments/${encodeURIComponent(id)}/cancel`, { method: "POST" }),
  results: (id) => request(`experiments/${encodeURIComponent(id)}/results`),
  // one page: {items, limit, next, next_cursor}; query: {cell, status, limit, cursor}
  runs: (id, query) => request(`experiments/${encodeURIComponent(id)}/runs`, { query }),
  run: (id, signal) => request(`runs/${encodeURIComponent(id)}`, { signal }),
  trajectory: (id, body, signal) =>
    request(`runs/${encodeURIComponent(id)}/trajectory`, { method: "POST", body, signal }),
};

/**
 * Long-poll an experiment: resolves with its new state, or null when it did not change
 * within `wait` seconds (304).
 */
export async function waitExperiment(id, version, wait, signal) {
  const response = await request(`experiments/${encodeURIComponent(id)}`, {
    query: { wait },
    headers: version !== null && version !== undefined ? { "If-None-Match": `"v${version}"` } : {},
    signal,
    raw: true,
  });
  if (response.status === 304) return null;
  return response.json();
}

/** Download a URL of the API as a file (fetch, so that the token goes along). */
export async function download(path, filename) {
  const response = await request(path, { raw: true, headers: { Accept: "*/*" } });
  const blob = await response.blob();
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = filename;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}
