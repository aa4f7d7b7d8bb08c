// The dashboard's entry: a hash router over five pages, the settings (API token), the health line.
//   #/                      experiments (list, filter, live progress, cancel)
//   #/new[?from=<id>]       new experiment (form from the JSON Schema)
//   #/experiments/<id>      one experiment (results, figures, runs, downloads)
//   #/runs/compare?ids=a,b  2-4 runs side by side (metrics, histories)
//   #/runs/<id>/arm         the arm window of one run
//   #/compare?ids=a,b[,…]   experiments side by side (spec differences, aligned results, plots)

import { api, getToken, onUnauthorized, setToken } from "./api.js";
import { clear, flash, h } from "./dom.js";

const routes = [
  [/^\/?$/, () => import("./pages/experiments.js"), "experiments"],
  [/^\/new$/, () => import("./pages/new.js"), "new"],
  [/^\/experiments\/([^/]+)$/, () => import("./pages/experiment.js"), "experiments"],
  [/^\/runs\/compare$/, () => import("./pages/run_compare.js"), "experiments"], // before a run id
  [/^\/runs\/([^/]+)(?:\/arm)?$/, () => import("./pages/arm.js"), "experiments"],
  [/^\/compare$/, () => import("./pages/compare.js"), "experiments"],
];

const main = document.getElementById("main");
let cleanup = null;
let generation = 0;

function parseHash() {
  // the path is decoded; the query is left to URLSearchParams (a search for "a&b" stays one value)
  const raw = location.hash.replace(/^#/, "") || "/";
  const cut = raw.indexOf("?");
  const path = decodeURIComponent(cut < 0 ? raw : raw.slice(0, cut)) || "/";
  return { path, query: new URLSearchParams(cut < 0 ? "" : raw.slice(cut + 1)) };
}

async function route() {
  const { path, query } = parseHash();
  const mine = ++generation;
  if (cleanup) {
    try {
      cleanup();
    } catch (exc) {
      console.warn(exc);
    }
    cleanup = null;
  }
  const match = routes.find(([re]) => re.test(path));
  for (const a of document.querySelectorAll("nav a[data-nav]")) {
    if (match && a.dataset.nav === match[2]) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  }
  clear(main);
  if (!match) {
    main.append(h("h1", { text: "Not found" }), h("p", null, "No page at ", h("code", { text: path }), ". ",
      h("a", { href: "#/", text: "Back to the experiments" })));
    return;
  }
  const [re, load] = match;
  const params = re.exec(path).slice(1);
  try {
    const page = await load();
    if (mine !== generation) return;
    cleanup = (await page.mount(main, { params, query })) || null;
    if (mine !== generation && cleanup) cleanup();
  } catch (exc) {
    if (mine !== generation) return;
    console.warn(exc);
    main.append(h("div.error-box", { role: "alert" }, h("strong", { text: "This page could not be shown: " }),
      exc.message || String(exc)));
  }
}

// ---------------------------------------------------------------- settings: the API token

const settings = document.getElementById("settings");
const tokenInput = document.getElementById("token-input");
tokenInput.value = getToken();
document.getElementById("token-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  setToken(tokenInput.value.trim());
  settings.open = false;
  flash(tokenInput.value.trim() ? "Token saved." : "Token cleared.", "info");
  route();
});
onUnauthorized(() => {
  settings.open = true;
  tokenInput.focus();
  flash("The server requires an API token: enter it under Settings.");
});

// ---------------------------------------------------------------- health line

const healthEl = document.getElementById("health");
async function health() {
  try {
    const hz = await api.health();
    const q = hz.queue || {};
    healthEl.textContent = hz.status === "ok"
      ? `● ok · ${q.running ?? 0} running · ${q.queued ?? 0} queued`
      : "● unavailable";
    healthEl.className = `health health-${hz.status === "ok" ? "ok" : "bad"}`;
  } catch (exc) {
    healthEl.textContent = exc.status === 503 ? "● database unavailable" : "● server unreachable";
    healthEl.className = "health health-bad";
  }
}
health();
setInterval(() => {
  if (!document.hidden) health();
}, 5000);

window.addEventListener("hashchange", route);
route();
