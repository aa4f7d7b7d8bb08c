// Run compare: 2-4 runs side by side (#/runs/compare?ids=a,b[,c,d], GET /runs/{id} each). A header per run
// (its experiment's name, its cell's parameters and its run index; its arm window), the metrics as a table
// with Δ against the first run, and for every history any of them has one line chart with one line per run.

import { api } from "../api.js";
import { color, plot } from "../charts.js";
import { clear, h, num } from "../dom.js";

export const MIN_RUNS = 2;
export const MAX_RUNS = 4;
const MAX_CHARTS = 40; // histories drawn (a run of many targets has one per target); the rest are listed

/** What a history's index counts: a generation (HAEA) or a processed target (the networks' loops). */
export function historyAxis(name) {
  if (/^(best|mean|var|worst)(\[\d+\])?$|fitness/.test(name)) return { xlabel: "generation", first: 0 };
  if (/^(threshold|ts_size|generations|accepted|rejected)(\[\d+\])?$/.test(name)) return { xlabel: "target processed", first: 1 };
  return { xlabel: "index", first: 0 };
}

function deltaText(d) {
  if (d === null || d === undefined || !Number.isFinite(d)) return "—";
  return d > 0 ? `+${num(d)}` : num(d);
}

/** The history names of the runs, in the first run's order, then the others' new ones. */
function historyNames(runs) {
  const names = [];
  for (const r of runs) {
    for (const [k, v] of Object.entries(r.histories || {})) {
      if (Array.isArray(v) && v.some((x) => Number.isFinite(x)) && !names.includes(k)) names.push(k);
    }
  }
  return names;
}

/**
 * The runs' headers: {full: "name · joints=2 · run 0", short: the parts that differ between the runs (the run
 * always)}; made distinct with the run id where two would read the same. about: experiment id -> {name, cells}.
 */
export function runHeaders(runs, about) {
  const parts = runs.map((r) => {
    const e = about.get(r.experiment_id) || {};
    const cell = e.cells?.get(r.cell_index) ?? `cell ${r.cell_index}`;
    return [e.name || r.experiment_id, cell === "default" ? "" : cell, `run ${r.run_index}`];
  });
  const differs = [0, 1].map((k) => new Set(parts.map((p) => p[k])).size > 1);
  const heads = parts.map((p) => ({ full: p.filter(Boolean).join(" · "),
    short: p.filter((text, k) => text && (k === 2 || differs[k])).join(" · ") }));
  for (const key of ["full", "short"]) {
    const seen = heads.map((hd) => hd[key]);
    heads.forEach((hd, i) => {
      if (seen.indexOf(hd[key]) !== seen.lastIndexOf(hd[key])) hd[key] = `${hd[key]} (${runs[i].id})`;
    });
  }
  return heads;
}

/** Per experiment of the runs: its name and its cells' labels (their parameters), from its spec's plan. */
async function experimentsOf(runs, signal) {
  const about = new Map();
  await Promise.all([...new Set(runs.map((r) => r.experiment_id))].map(async (id) => {
    try {
      const exp = await api.experiment(id);
      const plan = await api.estimate(exp.spec, signal).catch(() => ({ cells: [] })); // no longer plans: "cell N"
      about.set(id, { name: exp.name || `${exp.protocol} ${id}`, cells: new Map(plan.cells.map((c) => [c.index, c.label])) });
    } catch (exc) {
      if (exc.name === "AbortError") throw exc; // an experiment gone: its id stands for its name
    }
  }));
  return about;
}

function metricNames(runs) {
  const names = [];
  for (const r of runs) for (const k of Object.keys(r.metrics || {})) if (!names.includes(k)) names.push(k);
  return names;
}

export async function mount(root, { query }) {
  const ids = (query.get("ids") || "").split(",").map((s) => s.trim()).filter(Boolean);
  const crumbs = h("p.crumbs", null, h("a", { href: "#/", text: "Experiments" }), " / compare runs");
  const loading = h("p.loading", { text: "Loading…" });
  clear(root).append(crumbs, h("h1", { text: "Compare runs" }), loading);
  const fail = (...message) => loading.replaceWith(h("div.error-box#run-compare-error", { role: "alert" }, ...message));
  if (ids.length < MIN_RUNS || ids.length > MAX_RUNS || new Set(ids).size !== ids.length) {
    fail(`Compare takes ${MIN_RUNS} to ${MAX_RUNS} different run ids (got ${ids.length}): tick them in an experiment's runs table.`);
    return null;
  }
  const ctrl = new AbortController();
  const got = await Promise.all(ids.map((id) => api.run(id, ctrl.signal).then((r) => ({ run: r }), (error) => ({ error }))));
  const missing = got.map((g, i) => [ids[i], g.error]).filter(([, e]) => e);
  if (missing.length) {
    const notFound = missing.filter(([, e]) => e.status === 404).map(([id]) => id);
    const other = missing.filter(([, e]) => e.status !== 404);
    fail(notFound.length ? `No run with the id ${notFound.join(", ")}: it may have been deleted or the link is wrong. ` : "",
      other.length ? `Could not load ${other.map(([id, e]) => `${id} (${e.message})`).join(", ")}. ` : "",
      h("a", { href: "#/", text: "Back to the experiments" }));
    return () => ctrl.abort();
  }
  const runs = got.map((g) => g.run);
  const about = await experimentsOf(runs, ctrl.signal);
  const heads = runHeaders(runs, about);

  // ---- who they are
  const line = (label, cells) => h("tr", null, h("th", { scope: "row", text: label }), cells);
  const runsTable = h("table.data#run-compare-runs", null,
    h("caption", { text: `${runs.length} runs; the first is the baseline of Δ` }),
    h("thead", null, h("tr", null, h("td"), runs.map((r, i) => h("th", { scope: "col", dataset: { run: r.id } },
      h("span.swatch", { style: `--c:${color(i)}` }), heads[i].full)))),
    h("tbody", null,
      line("Run", runs.map((r) => h("td", null, h("a", { href: `#/runs/${encodeURIComponent(r.id)}/arm`,
        title: "Its arm window" }, h("code.run-id", { text: r.id }))))),
      line("Experiment", runs.map((r) => h("td", null, h("a", { href: `#/experiments/${encodeURIComponent(r.experiment_id)}` },
        about.get(r.experiment_id)?.name || "", " ", h("code", { text: r.experiment_id }))))),
      line("Cell", runs.map((r) => h("td", { text: `${about.get(r.experiment_id)?.cells.get(r.cell_index) ?? ""} (cell ${r.cell_index})` }))),
      line("Run index", runs.map((r) => h("td.num", { text: String(r.run_index) }))),
      line("Status", runs.map((r) => h("td", { text: r.status })))));

  // ---- the metrics side by side
  const metrics = metricNames(runs);
  const base = runs[0].metrics || {};
  const metricsTable = metrics.length ? h("table.data#run-compare-metrics", null,
    h("caption", { text: "Metrics of each run; Δ: the run's value minus the first run's" }),
    h("thead", null, h("tr", null, h("th", { scope: "col", text: "Metric" }),
      runs.map((r, i) => h("th.num", { scope: "col", text: heads[i].short, title: heads[i].full })),
      runs.slice(1).map((r, i) => h("th.num", { scope: "col", text: `Δ ${heads[i + 1].short}`, title: `${heads[i + 1].full} − ${heads[0].full}` })))),
    h("tbody", null, metrics.map((m) => h("tr", { dataset: { metric: m } }, h("th", { scope: "row", text: m }),
      runs.map((r) => h("td.num.value", { text: num(r.metrics?.[m]) })),
      runs.slice(1).map((r) => {
        const a = r.metrics?.[m];
        const b = base[m];
        return h("td.num.delta", { text: Number.isFinite(a) && Number.isFinite(b) ? deltaText(a - b) : "—" });
      })))))
    : h("p.muted", { text: "These runs have no metrics (not succeeded yet?)." });

  // ---- one chart per history
  const names = historyNames(runs);
  const shown = names.slice(0, MAX_CHARTS);
  const figures = h("div.figures#run-compare-figures");
  const drawn = shown.map((name, k) => {
    const { xlabel, first } = historyAxis(name);
    const caption = `${name} of each run against the ${xlabel}${runs.some((r) => !r.histories?.[name]) ? " (a run without it has no line)" : ""}.`;
    const canvas = h("canvas.chart.run-compare-plot", { id: `run-compare-plot-${k}`, role: "img",
      "aria-label": `${name}. ${caption}`, dataset: { history: name } });
    figures.append(h("figure.figure", null, h("h3", { text: name }), canvas,
      h("ul.legend", { "aria-label": `${name}: legend` }, runs.map((r, i) =>
        h("li", null, h("span.swatch", { style: `--c:${color(i)}` }), r.id))),
      h("figcaption", { text: caption })));
    const series = runs.map((r, i) => {
      const y = (r.histories?.[name] || []).map((v) => (Number.isFinite(v) ? v : null));
      return { type: "line", x: y.map((_, j) => j + first), y, color: color(i), width: 1.8 };
    });
    return () => plot(canvas, { xlabel, ylabel: name, series });
  });

  loading.replaceWith(
    h("section", { "aria-labelledby": "rc-runs-title" }, h("h2#rc-runs-title", { text: "Runs" }), h("div.table-wrap", null, runsTable)),
    h("section", { "aria-labelledby": "rc-metrics-title" }, h("h2#rc-metrics-title", { text: "Metrics" }),
      h("div.table-wrap", null, metricsTable)),
    h("section", { "aria-labelledby": "rc-hist-title" }, h("h2#rc-hist-title", { text: "Histories" }),
      names.length ? null : h("p.muted", { text: "These runs have no histories." }),
      names.length > shown.length ? h("p.hint", { text: `The first ${shown.length} of ${names.length} histories; not drawn: ${names.slice(shown.length).join(", ")}.` }) : null,
      figures));
  const redraw = () => drawn.forEach((d) => d());
  redraw();
  const onResize = () => {
    clearTimeout(onResize.timer);
    onResize.timer = setTimeout(redraw, 150);
  };
  window.addEventListener("resize", onResize);
  return () => {
    ctrl.abort();
    clearTimeout(onResize.timer);
    window.removeEventListener("resize", onResize);
  };
}
