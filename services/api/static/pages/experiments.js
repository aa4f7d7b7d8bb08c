// Experiments: the list, searched (q: name, notes, id), filtered by status, protocol and tag and by the
// filter language (filter: params, metrics per cell, tags, status, protocol, dates; docs/api.md), sorted by
// a column or a metric, with live progress, cancel buttons and a selection to compare. The state lives in the
// hash's query (#/?q=…&filter=…&protocol=…&tag=…&status=…&sort=…&order=…&offset=…), so a view can be bookmarked.
// Polls GET /experiments every 1.5 s while something is active (5 s otherwise), not while hidden.

import { api } from "../api.js";
import { TERMINAL, badge, clear, flash, h, when } from "../dom.js";
import { progressInfo, runningText } from "../progress.js";

export { runningText };

const STATUSES = ["queued", "running", "succeeded", "failed", "cancelled"];
const PAGE = 25;
const DEBOUNCE_MS = 300;
const MAX_COMPARED = 10; // GET /compare takes 2..10 ids
const COLUMNS = [ // [header, sort key or null]
  ["Experiment", "name"], ["Protocol", "protocol"], ["Status", "status"], ["Progress", null], ["Created", "created"],
  ["Actions", null]];
const DEFAULT = { sort: "created", order: "desc" };

export function progressCell(exp) {
  const { percent, parts, label } = progressInfo(exp);
  return h("div.progress-cell", null,
    h("progress", { max: 100, value: percent, "aria-label": label }),
    h("span.progress-text", { text: parts.join(" · ") }));
}

/** Tags as small chips; `onPick(tag)` makes each a button (filter by it). */
export function tagChips(tags, onPick) {
  if (!tags?.length) return null;
  return h("span.tags", null, tags.map((t) => (onPick
    ? h("button.tag", { type: "button", text: t, title: `Show the experiments tagged ${t}`, on: { click: () => onPick(t) } })
    : h("span.tag", { text: t }))));
}

export async function mount(root, { query }) {
  const state = {
    q: query.get("q") || "",
    status: query.get("status") || "",
    protocol: query.get("protocol") || "",
    tag: query.get("tag") || "",
    filter: query.get("filter") || "",
    sort: query.get("sort") || DEFAULT.sort,
    order: query.get("order") === "asc" ? "asc" : query.get("order") === "desc" ? "desc" : DEFAULT.order,
    offset: Number(query.get("offset") || 0) || 0,
  };
  const selected = new Set(); // ids checked to compare (kept across filters and pages)
  let timer = null;
  let typing = null;
  let stopped = false;
  let inFlight = null;
  const knownTags = new Set();

  const change = (patch) => {
    Object.assign(state, patch, { offset: patch.offset ?? 0 });
    refresh(true);
  };
  const later = (fn) => {
    clearTimeout(typing);
    typing = setTimeout(fn, DEBOUNCE_MS);
  };

  const search = h("input#search", { type: "search", value: state.q, placeholder: "name, notes or id", autocomplete: "off",
    spellcheck: "false", maxlength: 200, on: { input: () => later(() => change({ q: search.value.trim() })) } });
  const statusFilter = h("select#status-filter", { on: { change: () => change({ status: statusFilter.value }) } },
    h("option", { value: "", text: "all" }), STATUSES.map((s) => h("option", { value: s, text: s })));
  statusFilter.value = state.status;
  const protocolFilter = h("select#protocol-filter", { on: { change: () => change({ protocol: protocolFilter.value }) } },
    h("option", { value: "", text: "all" }));
  if (state.protocol) protocolFilter.append(h("option", { value: state.protocol, text: state.protocol }));
  protocolFilter.value = state.protocol;
  const tagList = h("datalist#tag-options");
  const tagFilter = h("input#tag-filter", { type: "text", value: state.tag, placeholder: "a whole tag", autocomplete: "off",
    spellcheck: "false", maxlength: 40, list: "tag-options", size: 14,
    on: { input: () => later(() => change({ tag: tagFilter.value.trim() })) } });
  const filterError = h("p.field-error#filter-error", { role: "alert", hidden: true });
  const filterBox = h("input#filter", { type: "text", value: state.filter, autocomplete: "off", spellcheck: "false",
    maxlength: 2000, size: 48, "aria-describedby": "filter-error filter-help",
    placeholder: "metrics.DT_m < 30 and params.robot.joints = 3",
    on: { input: () => later(() => change({ filter: filterBox.value.trim() })) } });
  const filterHelp = h("span.muted#filter-help", { text: "terms joined by and: params.<key>, metrics.<name> (a " +
    "cell's mean over its runs; one cell must satisfy them all), tag, status, protocol, created > '2026-12-01'" });
  const sortMetric = h("select#sort-metric", { on: { change: () => change(sortMetric.value
    ? { sort: `metrics.${sortMetric.value}`, order: "asc" } : { sort: DEFAULT.sort, order: DEFAULT.order }) } },
    h("option", { value: "", text: "a column" }));
  const metricOf = (sort) => (sort.startsWith("metrics.") ? sort.slice("metrics.".length) : "");
  if (metricOf(state.sort)) sortMetric.append(h("option", { value: metricOf(state.sort), text: metricOf(state.sort) }));
  sortMetric.value = metricOf(state.sort);
  const selectShown = h("button#select-shown", { type: "button", text: "Select the shown",
    title: `Tick every experiment of this page (at most ${MAX_COMPARED} can be compared)`,
    on: { click: () => {
      for (const tr of tbody.querySelectorAll("tr[data-id]")) {
        selected.add(tr.dataset.id);
        const box = tr.querySelector("input.select-row");
        if (box) box.checked = true;
      }
      renderSelection();
    } } });
  const clearButton = h("button#clear-filters", { type: "button", text: "Clear", title: "Clear the search and the filters",
    on: { click: () => {
      search.value = "";
      tagFilter.value = "";
      filterBox.value = "";
      statusFilter.value = "";
      protocolFilter.value = "";
      change({ q: "", tag: "", status: "", protocol: "", filter: "" });
    } } });
  const compareButton = h("button#compare-selected", { type: "button", text: "Compare selected", disabled: true,
    on: { click: () => {
      location.hash = `#/compare?ids=${[...selected].join(",")}`;
    } } });
  const selectionText = h("span.muted#selection-text", { "aria-live": "polite" });

  const headRow = h("tr", null,
    h("th", { scope: "col" }, h("span.visually-hidden", { text: "Select" })),
    COLUMNS.map(([text, key]) => {
      if (!key) return h("th", { scope: "col", text });
      const button = h("button.sort", { type: "button", dataset: { sort: key }, text,
        on: { click: () => change(state.sort === key
          ? { sort: key, order: state.order === "asc" ? "desc" : "asc", offset: 0 }
          : { sort: key, order: key === "created" ? "desc" : "asc", offset: 0 }) } });
      return h("th", { scope: "col", dataset: { sort: key } }, button);
    }));
  const tbody = h("tbody");
  const caption = h("caption#experiments-caption");
  const table = h("table.data#experiments-table", { "aria-describedby": "experiments-caption" }, caption,
    h("thead", null, headRow), tbody);
  const summary = h("p.muted#list-summary", { role: "status", "aria-live": "polite" });
  const prev = h("button", { type: "button", text: "← Previous", on: { click: () => change({ offset: Math.max(0, state.offset - PAGE) }) } });
  const next = h("button", { type: "button", text: "Next →", on: { click: () => change({ offset: state.offset + PAGE }) } });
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
      h("label", { for: "search", text: "Search" }), search,
      h("label", { for: "status-filter", text: "Status" }), statusFilter,
      h("label", { for: "protocol-filter", text: "Protocol" }), protocolFilter,
      h("label", { for: "tag-filter", text: "Tag" }), tagFilter, tagList, clearButton),
    h("div.toolbar", { role: "search" },
      h("label", { for: "filter", text: "Filter" }), filterBox,
      h("label", { for: "sort-metric", text: "Sort by metric" }), sortMetric, filterHelp),
    filterError,
    h("div.toolbar", null, compareButton, selectShown, selectionText, h("span.spacer"), prev, next),
    summary, empty, h("div.table-wrap", null, table));

  api.protocols().then((data) => {
    if (stopped) return;
    for (const p of data.protocols) {
      if (p.name !== state.protocol) protocolFilter.append(h("option", { value: p.name, text: p.name }));
    }
    protocolFilter.value = state.protocol;
    const metrics = [...new Set(data.protocols.flatMap((p) => p.metrics || []))].sort();
    for (const m of metrics) if (m !== metricOf(state.sort)) sortMetric.append(h("option", { value: m, text: m }));
    sortMetric.value = metricOf(state.sort);
  }).catch((exc) => console.warn(`protocols: ${exc.message}`));

  function renderSelection() {
    const n = selected.size;
    compareButton.disabled = n < 2 || n > MAX_COMPARED;
    compareButton.textContent = n ? `Compare selected (${n})` : "Compare selected";
    selectionText.textContent = n > MAX_COMPARED ? `At most ${MAX_COMPARED} experiments can be compared.`
      : n === 1 ? "Select one more to compare." : "";
  }

  function renderHead() {
    for (const th of headRow.querySelectorAll("th[data-sort]")) {
      const key = th.dataset.sort;
      if (key === state.sort) th.setAttribute("aria-sort", state.order === "asc" ? "ascending" : "descending");
      else th.removeAttribute("aria-sort");
      const button = th.querySelector("button");
      button.dataset.dir = key === state.sort ? state.order : "";
    }
    const words = { created: "newest first", name: "by name", protocol: "by protocol", status: "by status" };
    caption.textContent = metricOf(state.sort)
      ? `Experiments by their matching cells' mean ${metricOf(state.sort)}, ${state.order === "asc" ? "smallest" : "largest"} first`
      : state.sort === "created"
      ? `Experiments, ${state.order === "desc" ? "newest" : "oldest"} first`
      : `Experiments ${words[state.sort] || state.sort}, ${state.order === "asc" ? "ascending" : "descending"}`;
  }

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

  function matchedLine(cells) {
    if (!cells?.length) return null;
    const number = (v) => (v === null || v === undefined ? "–" : Number(v).toPrecision(4).replace(/\.?0+$/, ""));
    return h("ul.matched-cells", null, cells.map((c) => h("li.muted", {
      text: `${c.label} (${c.runs} run${c.runs === 1 ? "" : "s"})${Object.keys(c.metrics).length ? ": " : ""}` +
        Object.entries(c.metrics).map(([m, v]) => `${m} ${number(v)}`).join(", ") })));
  }

  function row(exp, cells) {
    const actions = h("td.actions");
    if (!TERMINAL.has(exp.status)) {
      const button = h("button.danger", { type: "button", text: "Cancel", "aria-label": `Cancel experiment ${exp.id}`,
        dataset: { focus: "cancel" } });
      button.addEventListener("click", () => cancel(exp, button));
      actions.append(button);
    }
    actions.append(h("a.button", { href: `#/new?from=${encodeURIComponent(exp.id)}`, text: "Clone",
      "aria-label": `New experiment from the spec of ${exp.id}`, dataset: { focus: "clone" } }));
    const check = h("input.select-row", { type: "checkbox", checked: selected.has(exp.id), dataset: { focus: "check" },
      "aria-label": `Select ${exp.name || exp.id} to compare`,
      on: { change: () => {
        if (check.checked) selected.add(exp.id);
        else selected.delete(exp.id);
        renderSelection();
      } } });
    return h("tr", { dataset: { id: exp.id, status: exp.status } },
      h("td", null, check),
      h("td", null, h("a", { href: `#/experiments/${encodeURIComponent(exp.id)}`, dataset: { focus: "link" } },
        exp.name ? h("span", null, h("strong", { text: exp.name }), " ", h("code.muted", { text: exp.id })) : h("code", { text: exp.id })),
        tagChips(exp.tags, (t) => {
          tagFilter.value = t;
          change({ tag: t });
        }),
        matchedLine(cells)),
      h("td", { text: exp.protocol }),
      h("td", null, badge(exp.status)),
      h("td", null, progressCell(exp)),
      h("td", { text: when(exp.created_at) }),
      actions);
  }

  function filtered() {
    return Boolean(state.status || state.protocol || state.tag || state.q || state.filter);
  }

  function hashOf() {
    const params = new URLSearchParams();
    for (const key of ["q", "filter", "status", "protocol", "tag"]) if (state[key]) params.set(key, state[key]);
    if (state.sort !== DEFAULT.sort || state.order !== DEFAULT.order) {
      params.set("sort", state.sort);
      params.set("order", state.order);
    }
    if (state.offset) params.set("offset", String(state.offset));
    const qs = params.toString();
    return `#/${qs ? `?${qs}` : ""}`;
  }

  async function refresh(userAction = false) {
    clearTimeout(timer);
    if (stopped) return;
    if (inFlight) inFlight.abort();
    const ctrl = new AbortController();
    inFlight = ctrl;
    let active = false;
    renderHead();
    const wanted = hashOf();
    if (userAction && location.hash !== wanted) history.replaceState(null, "", wanted);
    try {
      const list = await api.experiments({
        status: state.status || undefined, protocol: state.protocol || undefined, tag: state.tag || undefined,
        q: state.q || undefined, filter: state.filter || undefined, sort: state.sort, order: state.order,
        limit: PAGE, offset: state.offset,
      }, ctrl.signal);
      if (stopped || ctrl.signal.aborted) return;
      showFilterError(null);
      const focused = document.activeElement?.closest?.("#experiments-table tbody tr");
      const focusId = focused?.dataset?.id;
      const focusRole = document.activeElement?.dataset?.focus;
      const matched = new Map();
      for (const c of list.cells || []) matched.set(c.experiment, [...(matched.get(c.experiment) || []), c]);
      clear(tbody).append(...list.items.map((e) => row(e, matched.get(e.id))));
      if (focusId) {
        const tr = tbody.querySelector(`tr[data-id="${CSS.escape(focusId)}"]`);
        (tr?.querySelector(`[data-focus="${focusRole}"]`) || tr?.querySelector("a"))?.focus();
      }
      for (const e of list.items) for (const t of e.tags || []) knownTags.add(t);
      const current = [...tagList.options].map((o) => o.value).join();
      const tags = [...knownTags].sort();
      if (current !== tags.join()) clear(tagList).append(...tags.map((t) => h("option", { value: t })));
      active = list.items.some((e) => !TERMINAL.has(e.status));
      const first = list.total ? state.offset + 1 : 0;
      summary.textContent = list.total
        ? `${first}–${state.offset + list.items.length} of ${list.total}${filtered() ? " matching" : ""}`
        : filtered() ? `No ${state.status ? `${state.status} ` : ""}experiments${state.protocol || state.tag || state.q
          || state.filter ? " match the search and filters" : ""}.` : "";
      empty.hidden = list.total > 0 || filtered();
      table.hidden = list.total === 0;
      prev.disabled = state.offset === 0;
      next.disabled = state.offset + list.items.length >= list.total;
      renderSelection();
    } catch (exc) {
      if (exc.name === "AbortError") return;
      const problem = exc.problems?.find((p) => p.field === "filter" || p.field === "sort");
      if (problem) {
        showFilterError(problem.msg);
        summary.textContent = "The filter is not valid: nothing is listed until it is corrected.";
        clear(tbody);
        table.hidden = true;
      } else summary.textContent = `Could not load the experiments: ${exc.message}`;
    } finally {
      if (inFlight === ctrl) inFlight = null;
    }
    if (!stopped) timer = setTimeout(tick, active ? 1500 : 5000);
  }

  function showFilterError(message) {
    filterError.hidden = !message;
    filterError.textContent = message || "";
    if (message) filterBox.setAttribute("aria-invalid", "true");
    else filterBox.removeAttribute("aria-invalid");
  }

  function tick() {
    if (document.hidden) timer = setTimeout(tick, 1000);
    else refresh();
  }

  await refresh();
  return () => {
    stopped = true;
    clearTimeout(timer);
    clearTimeout(typing);
    if (inFlight) inFlight.abort();
  };
}
