// Experiments: the list (newest first), filtered by status, with live progress and cancel buttons.
// Polls GET /experiments every 1.5 s while something is active (5 s otherwise), not while hidden.

import { api } from "../api.js";
import { TERMINAL, badge, clear, flash, h, when } from "../dom.js";

const STATUSES = ["queued", "running", "succeeded", "failed", "cancelled"];
const PAGE = 25;

export function progressCell(exp) {
  const p = exp.progress;
  const pct = Math.round(100 * (p.fraction || 0));
  const parts = [`${p.runs_done}/${p.runs_total} runs`];
  if (p.runs_running) parts.push(`${p.runs_running} running`);
  if (p.runs_failed) parts.push(`${p.runs_failed} failed`);
  if (p.runs_cancelled) parts.push(`${p.runs_cancelled} cancelled`);
  const inner = runningText(p.running);
  return h("div.progress-cell", null,
    h("progress", { max: 100, value: pct, "aria-label": `${exp.id}: ${pct}% of runs done` }),
    h("span.progress-text", { text: parts.join(" · ") + (inner ? ` · ${inner}` : "") }));
}

/** "targets 6/80" from the running runs' progress ({done,total,...} or {targets_done, targets_total}). */
export function runningText(running) {
  if (!running || typeof running !== "object") return "";
  const done = running.targets_done ?? running.done;
  const total = running.targets_total ?? running.total;
  if (Number.isFinite(done) && Number.isFinite(total) && total > 0) return `in runs: ${done}/${total} targets`;
  return "";
}

export async function mount(root, { query }) {
  let status = query.get("status") || "";
  let offset = Number(query.get("offset") || 0) || 0;
  let timer = null;
  let stopped = false;
  let inFlight = null;

  const filter = h("select#status-filter", {
    on: {
      change: () => {
        status = filter.value;
        offset = 0;
        refresh(true);
      },
    },
  }, h("option", { value: "", text: "all" }), STATUSES.map((s) => h("option", { value: s, text: s })));
  filter.value = status;

  const tbody = h("tbody");
  const table = h("table.data#experiments-table", { "aria-describedby": "experiments-caption" },
    h("caption#experiments-caption", { text: "Experiments, newest first" }),
    h("thead", null, h("tr", null,
      ["Experiment", "Protocol", "Status", "Progress", "Created", "Actions"].map((t) => h("th", { scope: "col", text: t })))),
    tbody);
  const summary = h("p.muted#list-summary", { role: "status", "aria-live": "polite" });
  const prev = h("button", { type: "button", text: "← Newer", on: { click: () => { offset = Math.max(0, offset - PAGE); refresh(true); } } });
  const next = h("button", { type: "button", text: "Older →", on: { click: () => { offset += PAGE; refresh(true); } } });
  const empty = h("div.empty", { hidden: true },
    h("h2", { text: "No experiments yet" }),
    h("p", null, "An experiment names a protocol from the source thesis (the motors' step response, HAEA searches, ",
      "networks learning to reach…), its parameters, a number of runs and a seed. ",
      "The service runs it here, in the background, and keeps every result."),
    h("p", null, h("a.button.primary", { href: "#/new", text: "Start an experiment" })));

  clear(root).append(
    h("div.page-head", null,
      h("h1", { text: "Experiments" }),
      h("a.button.primary", { href: "#/new", text: "New experiment" })),
    h("div.toolbar", { role: "search" },
      h("label", { for: "status-filter", text: "Status" }), filter,
      h("span.spacer"), prev, next),
    summary, empty, h("div.table-wrap", null, table));

  async function cancel(exp, button) {
    if (!confirm(`Cancel experiment ${exp.name || exp.id}? Queued and running runs stop.`)) return;
    button.disabled = true;
    try {
      await api.cancel(exp.id);
      flash(`Experiment ${exp.id} cancelled.`, "info");
    } catch (exc) {
      flash(`Cancel failed: ${exc.message}`);
    }
    refresh(true);
  }

  function row(exp) {
    const actions = h("td.actions");
    if (!TERMINAL.has(exp.status)) {
      const button = h("button.danger", { type: "button", text: "Cancel", "aria-label": `Cancel experiment ${exp.id}` });
      button.addEventListener("click", () => cancel(exp, button));
      actions.append(button);
    }
    actions.append(h("a.button", { href: `#/new?from=${encodeURIComponent(exp.id)}`, text: "Clone",
      "aria-label": `New experiment from the spec of ${exp.id}` }));
    return h("tr", { dataset: { id: exp.id, status: exp.status } },
      h("td", null, h("a", { href: `#/experiments/${encodeURIComponent(exp.id)}` },
        exp.name ? h("span", null, h("strong", { text: exp.name }), " ", h("code.muted", { text: exp.id })) : h("code", { text: exp.id }))),
      h("td", { text: exp.protocol }),
      h("td", null, badge(exp.status)),
      h("td", null, progressCell(exp)),
      h("td", { text: when(exp.created_at) }),
      actions);
  }

  async function refresh(userAction = false) {
    clearTimeout(timer);
    if (stopped) return;
    if (inFlight) inFlight.abort();
    const ctrl = new AbortController();
    inFlight = ctrl;
    let active = false;
    try {
      const list = await api.experiments({ status: status || undefined, limit: PAGE, offset });
      if (stopped || ctrl.signal.aborted) return;
      const focused = document.activeElement?.closest?.("tr")?.dataset?.id;
      clear(tbody).append(...list.items.map(row));
      if (focused) tbody.querySelector(`tr[data-id="${CSS.escape(focused)}"] a`)?.focus();
      active = list.items.some((e) => !TERMINAL.has(e.status));
      const first = list.total ? offset + 1 : 0;
      summary.textContent = list.total
        ? `${first}–${offset + list.items.length} of ${list.total}${status ? ` ${status}` : ""}`
        : status ? `No ${status} experiments.` : "";
      empty.hidden = list.total > 0 || Boolean(status);
      table.hidden = list.total === 0;
      prev.disabled = offset === 0;
      next.disabled = offset + list.items.length >= list.total;
      const url = `#/${status || offset ? `?${new URLSearchParams({ ...(status && { status }), ...(offset && { offset }) })}` : ""}`;
      if (userAction && location.hash !== url) history.replaceState(null, "", url);
    } catch (exc) {
      if (exc.name === "AbortError") return;
      summary.textContent = `Could not load the experiments: ${exc.message}`;
    } finally {
      if (inFlight === ctrl) inFlight = null;
    }
    if (!stopped) timer = setTimeout(tick, active ? 1500 : 5000);
  }

  function tick() {
    if (document.hidden) timer = setTimeout(tick, 1000);
    else refresh();
  }

  await refresh();
  return () => {
    stopped = true;
    clearTimeout(timer);
    if (inFlight) inFlight.abort();
  };
}
