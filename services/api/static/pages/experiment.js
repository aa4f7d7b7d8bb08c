// One experiment: status and live progress (long-poll with ETag), the source-style results table
// (mean ± std per cell and group), figures from the runs' histories and records, the runs, downloads.

import { api, download, waitExperiment } from "../api.js";
import { chartSVG, color, columnStats, histogram, mean, median, padCarry, plot } from "../charts.js";
import { TERMINAL, badge, clear, duration, flash, h, meanStd, num, pool, saveFile, short, when } from "../dom.js";
import { progressInfo, runningText } from "../progress.js";
import { sortable } from "../sortable.js";
import { annotate } from "./annotate.js";
import { parallelCoordinates } from "./parallel.js";
import { MAX_RUNS, MIN_RUNS } from "./run_compare.js";
import { tagChips } from "./experiments.js";
import { acrossCells } from "./sweep_plot.js";

const MAX_DETAILS = 40; // runs of the selected cell loaded for the figures
const RUNS_PAGE = 50; // runs of a cell per page of the runs table (GET /experiments/{id}/runs?cell=&limit=&cursor=)
const MAX_TARGET_CURVES = 8;
const LONG_TABLE = 24; // results rows past which the table starts folded (a sweep of 6 cells x 30 targets: 180)

// ---------------------------------------------------------------- figures

/** The figures the runs' data allows: [{id, title, caption, legend, draw(canvas)}]. */
export function figuresFor(runs) {
  const out = [];
  const ok = runs.filter(Boolean);
  if (!ok.length) return out;
  const hist = (key) => ok.map((r) => r.histories?.[key]).filter((a) => Array.isArray(a) && a.length);

  // HAEA convergence: population mean fitness per generation with the variance band, best
  const means = hist("mean");
  const vars = hist("var");
  if (means.length && vars.length === means.length) {
    const m = columnStats(padCarry(means)).mean;
    const v = columnStats(padCarry(vars)).mean;
    const b = columnStats(padCarry(hist("best"))).mean;
    const x = m.map((_, i) => i);
    const sd = v.map((a) => Math.sqrt(Math.max(0, a)));
    out.push({
      id: "fig-convergence",
      title: "Fitness per generation",
      caption: `Population mean fitness (mean over ${means.length} runs) with ± √(mean population variance), and the best fitness.`,
      legend: [{ label: "population mean", color: color(0) }, { label: "± sd band", color: color(0), band: true },
        { label: "best", color: color(1) }],
      draw: (c) => plot(c, {
        xlabel: "generation", ylabel: "fitness", series: [
          { type: "band", x, y: m.map((a, i) => a - sd[i]), y2: m.map((a, i) => a + sd[i]), color: color(0) },
          { type: "line", x, y: m, color: color(0), width: 2 },
          b.length ? { type: "line", x: b.map((_, i) => i), y: b, color: color(1), width: 1.5 } : null,
        ].filter(Boolean),
      }),
    });
  }

  // HAEA per target: best fitness per generation, mean ± std over runs, one curve per target
  const targetKeys = Object.keys(ok[0].histories || {}).filter((k) => /^best\[\d+\]$/.test(k))
    .sort((a, b) => Number(a.slice(5, -1)) - Number(b.slice(5, -1)));
  if (targetKeys.length) {
    const shown = targetKeys.slice(0, MAX_TARGET_CURVES);
    const series = [];
    shown.forEach((key, i) => {
      const st = columnStats(padCarry(hist(key)));
      const x = st.mean.map((_, g) => g);
      series.push({ type: "band", x, y: st.mean.map((a, g) => a - st.std[g]), y2: st.mean.map((a, g) => a + st.std[g]),
        color: color(i), alpha: 0.12 });
      series.push({ type: "line", x, y: st.mean, color: color(i), width: 1.8 });
    });
    out.push({
      id: "fig-best-per-target",
      title: "Best fitness per generation",
      caption: `Mean ± std over ${ok.length} runs, per target${targetKeys.length > shown.length ? ` (first ${shown.length} of ${targetKeys.length})` : ""}; a search that met f_min keeps its last value.`,
      legend: shown.map((k, i) => ({ label: `target ${k.slice(5, -1)}`, color: color(i) })),
      draw: (c) => plot(c, { xlabel: "generation", ylabel: "best fitness", series }),
    });
  }

  // nn-seeded: threshold after each target, per run and mean
  const thresholds = hist("threshold");
  if (thresholds.length) {
    const st = columnStats(padCarry(thresholds));
    const series = thresholds.map((t) => ({ type: "line", x: t.map((_, i) => i + 1), y: t, color: "#9a9a9a", width: 0.8, alpha: 0.7 }));
    series.push({ type: "line", x: st.mean.map((_, i) => i + 1), y: st.mean, color: color(1), width: 2 });
    out.push({
      id: "fig-threshold",
      title: "Nearby threshold T_H",
      caption: `Threshold after each processed target, ${thresholds.length} run(s) and their mean.`,
      legend: [{ label: "one run", color: "#9a9a9a" }, { label: "mean", color: color(1) }],
      draw: (c) => plot(c, { xlabel: "target processed", ylabel: "T_H (mu)", series }),
    });
  }

  // nn: training-set size after each target
  const sizes = hist("ts_size");
  if (sizes.length) {
    out.push({
      id: "fig-ts-size",
      title: "Training-set size",
      caption: "Samples in the training set after each processed target (rejected samples are queued or dropped).",
      legend: sizes.slice(0, 10).map((_, i) => ({ label: `run ${ok[i].run_index}`, color: color(i) })),
      draw: (c) => plot(c, { xlabel: "target processed", ylabel: "TS size", series: sizes.map((s, i) => ({
        type: "line", x: s.map((_, k) => k + 1), y: s, color: color(i), width: 1.2 })) }),
    });
  }

  // nn: distance distribution of the test targets
  const dT = ok.flatMap((r) => (r.records?.tested || []).map((t) => t.d_T)).filter(Number.isFinite);
  if (dT.length) {
    const { edges, counts } = histogram(dT);
    const med = median(dT);
    out.push({
      id: "fig-distance",
      title: "Distance to the test targets",
      caption: `Networks only: d_T on ${dT.length} test targets of ${ok.length} run(s); median ${num(med)} mu.`,
      legend: [{ label: "test targets", color: color(0) }, { label: `median ${num(med)} mu`, color: color(1) }],
      draw: (c) => plot(c, { xlabel: "d_T (mu)", ylabel: "test targets", series: [
        { type: "bars", x: edges, y: counts, color: color(0), alpha: 0.8 },
        { type: "vline", value: med, color: color(1), width: 2 }] }),
    });
  }

  // pareto-front: normalized distance against normalized movement over the exhaustive grid
  const pointsRun = ok.find((r) => Array.isArray(r.records?.points) && r.records.points.length);
  if (pointsRun) {
    const pts = pointsRun.records.points;
    const front = pts.filter((p) => p.pareto).sort((a, b) => a.T_n - b.T_n);
    const rest = pts.filter((p) => !p.pareto);
    const target = pointsRun.histories?.target;
    out.push({
      id: "fig-pareto",
      title: "Pareto front",
      caption: `Exhaustive grid of ${pts.length} commands${target ? `, target (${num(target[0])}, ${num(target[1])})` : ""}: ${front.length} non-dominated points.`,
      legend: [{ label: "grid point", color: "#9a9a9a" }, { label: "Pareto front", color: color(1) }],
      draw: (c) => plot(c, { xlabel: "normalized movement T_n", ylabel: "normalized distance d_n", series: [
        { type: "scatter", x: rest.map((p) => p.T_n), y: rest.map((p) => p.d_n), color: "#9a9a9a", radius: 2 },
        { type: "line", x: front.map((p) => p.T_n), y: front.map((p) => p.d_n), color: color(1), width: 1.5 },
        { type: "scatter", x: front.map((p) => p.T_n), y: front.map((p) => p.d_n), color: color(1), radius: 3.5 }] }),
    });
  }

  // step-response: normalized position against time for each reference
  const stepRun = ok.find((r) => Array.isArray(r.histories?.t) && Object.keys(r.histories).some((k) => k.startsWith("y[")));
  if (stepRun) {
    const t = stepRun.histories.t;
    const keys = Object.keys(stepRun.histories).filter((k) => k.startsWith("y["));
    out.push({
      id: "fig-step",
      title: "Step responses",
      caption: `The fuzzy-controlled motor's normalized position for ${keys.length} references (dashed), from rest.`,
      legend: keys.map((k, i) => ({ label: `ref ${k.slice(2, -1)}`, color: color(i) })),
      draw: (c) => plot(c, { xlabel: "time (s)", ylabel: "normalized position y", series: keys.flatMap((k, i) => [
        { type: "hline", value: Number(k.slice(2, -1)), color: color(i), dash: [4, 4], width: 0.8, alpha: 0.6 },
        { type: "line", x: t, y: stepRun.histories[k], color: color(i), width: 1.6 }]) }),
    });
  }
  return out;
}

/** A button that saves a chart's canvas as a PNG (the chart as drawn; its legend and caption are the page's). */
export function pngButton(canvas, name) {
  return h("button.small.png-download", { type: "button", text: "PNG", title: `save ${name}.png`,
    dataset: { for: canvas.id }, on: { click: () => canvas.toBlob((blob) => blob && saveFile(`${name}.png`, blob)) } });
}

/** A button that saves the chart as an SVG: the figure drawn again as vector paths and text (charts.chartSVG). */
export function svgButton(canvas, name) {
  const save = () => {
    const svg = chartSVG(canvas);
    if (svg) saveFile(`${name}.svg`, new Blob([svg], { type: "image/svg+xml" }));
  };
  return h("button.small.svg-download", { type: "button", text: "SVG", title: `save ${name}.svg (a vector drawing)`,
    dataset: { for: canvas.id }, on: { click: save } });
}

/** The PNG and SVG buttons of a chart drawn by charts.plot() or dotPlot(). */
export function chartButtons(canvas, name) {
  return [pngButton(canvas, name), " ", svgButton(canvas, name)];
}

function figureElement(fig) {
  const canvas = h("canvas.chart", { id: fig.id, role: "img", "aria-label": `${fig.title}. ${fig.caption}` });
  const el = h("figure.figure", null,
    h("h3", null, fig.title, " ", chartButtons(canvas, fig.id)), canvas,
    h("ul.legend", { "aria-label": `${fig.title}: legend` }, fig.legend.map((l) =>
      h("li", null, h(`span.swatch${l.band ? ".band" : ""}`, { style: `--c:${l.color}` }), l.label))),
    h("figcaption", { text: fig.caption }));
  return { el, canvas, draw: () => fig.draw(canvas) };
}

// ---------------------------------------------------------------- metric words

const UNIT_WORDS = { mu: "mu", deg: "degrees", s: "seconds", "%": "percent" };

const HEADER_UNITS = new Set(["mu", "deg", "s", "%"]); // counts (generations, samples...) say so in the tooltip

/** "DT_m (mu)": a column header with its unit; defs: Map name -> {label, description, unit, better}. */
export function metricHeader(name, defs) {
  const d = defs.get(name);
  return d && HEADER_UNITS.has(d.unit) ? `${name} (${d.unit})` : name;
}

/** The header's tooltip: what the metric measures, its unit and which way is better (GET /protocols/{name}). */
export function metricTip(name, defs) {
  const d = defs.get(name);
  if (!d) return `${name}: no definition in the glossary`;
  const unit = d.unit ? `, in ${UNIT_WORDS[d.unit] || d.unit}` : ", no unit";
  const better = d.better ? `; ${d.better} is better` : "";
  return `${d.label}: ${d.description}${unit}${better}`;
}

/** A legend of the metrics shown: one dt/dd per metric, and what mu is when a metric is in mu. */
export function metricLegend(metrics, defs, id) {
  if (!metrics.length || !defs.size) return null;
  const items = metrics.map((m) => [h("dt", null, h("code", { text: m })), h("dd", { text: metricTip(m, defs) })]);
  const mu = metrics.some((m) => defs.get(m)?.unit === "mu");
  return h(`details.metric-legend#${id}`, { open: true }, h("summary", { text: "What the columns mean" }),
    h("dl", null, items),
    mu ? h("p.hint", { text: "mu: the source's measure unit of length (a pixel of its simulator; each link is 80 mu long), not micro." }) : null);
}

// ---------------------------------------------------------------- the page

export async function mount(root, { params: [id] }) {
  let stopped = false;
  const ctrl = new AbortController();
  let exp = await api.experiment(id);
  let results = null;
  let runs = []; // the current page of the selected cell's runs
  let pageCursor = null; // cursor of the current page (null: the first)
  let pageStack = []; // cursors of the pages before it
  let nextCursor = null;
  const details = new Map();
  let cell = null;
  let drawn = [];
  let defs = new Map(); // the protocol's metric definitions (glossary), for headers, tooltips and the legend
  let groupLabel = "group"; // what the protocol's groups are (e.g. target)
  const runsSort = { index: null, dir: "asc" }; // the runs table's order, kept across refreshes
  const selectedRuns = new Map(); // run id -> "cell c run r", kept across cells and pages (run compare)

  const titleEl = h("h1");
  const tagsEl = h("p.tags-line#exp-tags");
  const notesEl = h("p.notes#exp-notes");
  const annotations = annotate(exp, (saved) => {
    exp = saved;
    renderHead();
  });
  const acrossEl = h("div#across");
  const acrossTitle = h("h2#across-title", { text: "Across cells" });
  const across = acrossCells(acrossEl, { header: (m) => metricHeader(m, defs), tip: (m) => metricTip(m, defs),
    groupLabel: () => groupLabel });
  const parallelEl = h("div#parallel");
  const parallel = parallelCoordinates(parallelEl, { header: (m) => metricHeader(m, defs) });
  const statusEl = h("div.status-line", { role: "status", "aria-live": "polite" });
  const cancelButton = h("button.danger#cancel", { type: "button", text: "Cancel experiment" });
  const actions = h("div.actions", null,
    cancelButton,
    h("a.button", { href: `#/new?from=${encodeURIComponent(id)}`, text: "New from this spec" }),
    h("button#dl-results-json", { type: "button", text: "Results JSON",
      on: { click: () => download(`experiments/${encodeURIComponent(id)}/results`, `${id}-results.json`).catch((e) => flash(e.message)) } }),
    h("button#dl-results-csv", { type: "button", text: "Results CSV",
      on: { click: () => download(`experiments/${encodeURIComponent(id)}/results.csv`, `${id}-results.csv`).catch((e) => flash(e.message)) } }),
    h("button#dl-runs-csv", { type: "button", text: "Runs CSV (long form)",
      title: "one line per run, group and metric, each parameter its own column (GET /experiments/{id}/export.csv)",
      on: { click: () => download(`experiments/${encodeURIComponent(id)}/export.csv`, `${id}-runs.csv`).catch((e) => flash(e.message)) } }),
    h("button", { type: "button", text: "Spec JSON",
      on: { click: () => saveFile(`${id}-spec.json`, `${JSON.stringify(exp.spec, null, 2)}\n`) } }));
  const specEl = h("pre.spec-preview");
  const summaryEl = h("div.table-wrap#summary");
  const cellSelect = h("select#cell-select");
  const cellField = h("div.toolbar", { hidden: true }, h("label", { for: "cell-select", text: "Cell" }), cellSelect);
  const figuresEl = h("div.figures#figures", { "aria-live": "off" });
  const figuresNote = h("p.muted#figures-note");
  const runsEl = h("div.table-wrap#runs");
  const prevButton = h("button#runs-prev", { type: "button", text: "Previous runs", hidden: true });
  const nextButton = h("button#runs-next", { type: "button", text: "Next runs", hidden: true });
  const pageText = h("span.muted#runs-page");
  const pager = h("div.toolbar#runs-pager", null, prevButton, nextButton, pageText);
  const compareRunsButton = h("button#compare-runs", { type: "button", text: "Compare selected runs", disabled: true,
    on: { click: () => {
      location.hash = `#/runs/compare?ids=${[...selectedRuns.keys()].map(encodeURIComponent).join(",")}`;
    } } });
  const clearRunsButton = h("button#clear-run-selection", { type: "button", text: "Clear selection", hidden: true,
    on: { click: () => {
      selectedRuns.clear();
      renderRuns();
    } } });
  const runSelectionText = h("span.muted#run-selection-text", { "aria-live": "polite" });
  const runCompareBar = h("div.toolbar#run-compare-bar", null, compareRunsButton, clearRunsButton, runSelectionText);
  const errorEl = h("div.error-box", { role: "alert", hidden: true });

  clear(root).append(
    h("p.crumbs", null, h("a", { href: "#/", text: "Experiments" }), " / ", h("code", { text: id })),
    h("div.page-head", null, titleEl, actions),
    tagsEl, notesEl, statusEl, errorEl, annotations.el,
    h("details.spec", null, h("summary", { text: "Spec" }), specEl),
    h("section", { "aria-labelledby": "results-title" }, h("h2#results-title", { text: "Results" }),
      h("p.hint", { text: "Mean ± standard deviation over the succeeded runs (n in the tooltip), per cell and group." }),
      summaryEl),
    h("section#across-section", { "aria-labelledby": "across-title" }, acrossTitle, acrossEl, parallelEl),
    h("section", { "aria-labelledby": "figures-title" }, h("h2#figures-title", { text: "Figures" }), cellField, figuresNote, figuresEl),
    h("section", { "aria-labelledby": "runs-title" }, h("h2#runs-title", { text: "Runs" }), runCompareBar, runsEl, pager));

  cancelButton.addEventListener("click", async () => {
    if (!confirm(`Cancel experiment ${exp.name || id}?`)) return;
    cancelButton.disabled = true;
    try {
      exp = await api.cancel(id);
      renderHead();
      refresh();
    } catch (exc) {
      flash(`Cancel failed: ${exc.message}`);
      cancelButton.disabled = false;
    }
  });
  cellSelect.addEventListener("change", () => {
    cell = Number(cellSelect.value);
    pageCursor = null;
    pageStack = [];
    refresh();
  });
  nextButton.addEventListener("click", () => {
    if (!nextCursor) return;
    pageStack.push(pageCursor);
    pageCursor = nextCursor;
    refresh();
  });
  prevButton.addEventListener("click", () => {
    if (!pageStack.length) return;
    pageCursor = pageStack.pop();
    refresh();
  });

  function renderHead() {
    titleEl.textContent = exp.name ? `${exp.name}` : `${exp.protocol} experiment`;
    clear(tagsEl).append(tagChips(exp.tags) || "");
    tagsEl.hidden = !exp.tags?.length;
    notesEl.textContent = exp.notes || "";
    notesEl.hidden = !exp.notes;
    const { percent, parts, label } = progressInfo(exp, { long: true });
    clear(statusEl).append(badge(exp.status), " ",
      h("progress#exp-progress", { max: 100, value: percent, "aria-label": label }), " ",
      h("span#exp-progress-text", { text: parts.join(" · ") }),
      h("span.muted", { text: ` · protocol ${exp.protocol} · seed ${exp.spec.seed} · created ${when(exp.created_at)}` +
        (exp.finished_at ? ` · finished ${when(exp.finished_at)}` : "") }));
    cancelButton.hidden = TERMINAL.has(exp.status);
    specEl.textContent = JSON.stringify(exp.spec, null, 2);
    errorEl.hidden = !exp.error;
    errorEl.textContent = exp.error ? `Error: ${exp.error}` : "";
  }

  /** cell index -> its label: its parameters ("joints=2", every cell has a row, runs or not), else "cell N". */
  function cellLabels() {
    const labels = new Map();
    for (const row of results?.rows || []) if (!labels.has(row.cell)) labels.set(row.cell, row.label);
    const cells = Math.round((exp.progress?.runs_total || 0) / (exp.spec?.runs || 1));
    for (let c = 0; c < cells; c++) if (!labels.has(c)) labels.set(c, `cell ${c}`);
    for (const r of runs) if (!labels.has(r.cell_index)) labels.set(r.cell_index, `cell ${r.cell_index}`);
    return labels;
  }

  function resultsState() {
    const p = exp.progress;
    if (results.status === "cancelled" || exp.status === "cancelled") {
      return `cancelled: ${p.runs_succeeded} of ${p.runs_total} runs succeeded, ${p.runs_cancelled} cancelled`;
    }
    if (!results.complete) return "partial, runs still going";
    return p.runs_failed ? `all runs finished, ${p.runs_failed} failed` : "all runs finished";
  }

  function renderSummary() {
    if (!results) return;
    across.update(results);
    parallel.update(results);
    // nothing across cells for one cell without groups: no empty section
    const cellCount = new Set((results.rows || []).map((r) => r.cell)).size;
    acrossTitle.textContent = cellCount > 1 ? "Across cells" : `Across the ${groupLabel}s`;
    acrossEl.closest("section").hidden = acrossEl.hidden && parallelEl.hidden;
    const rows = results.rows || [];
    const metrics = results.metrics || [];
    const multiCell = new Set(rows.map((r) => r.cell)).size > 1;
    const groupKeys = [];
    for (const r of rows) for (const k of Object.keys(r.group || {})) if (!groupKeys.includes(k)) groupKeys.push(k);
    const head = [multiCell ? "Cell" : null, ...groupKeys, "Runs", ...metrics].filter(Boolean);
    const numeric = new Set([...groupKeys, "Runs", ...metrics]);
    const table = h("table.data.results#results-table", null,
      h("caption", { text: `${results.protocol}: ${resultsState()} (${results.runs} runs per cell, seed ${results.seed})` }),
      h("thead", null, h("tr", null, head.map((t) => h(numeric.has(t) ? "th.num" : "th", metrics.includes(t)
        ? { scope: "col", text: metricHeader(t, defs), title: metricTip(t, defs), dataset: { metric: t } }
        : { scope: "col", text: t })))),
      h("tbody", null, rows.map((r) => h("tr", null,
        multiCell ? h("th", { scope: "row", text: r.label }) : null,
        groupKeys.map((k) => h("td.num", { text: r.group && k in r.group ? short(r.group[k]) : "" })),
        h("td.num", { text: String(r.runs) }),
        metrics.map((m) => {
          const st = r.metrics[m];
          return h("td.num", { text: st ? meanStd(st) : "—", title: st ? `n = ${st.n}` : "no value" });
        })))));
    // a long table (a sweep over targets) starts folded, so that the plots across cells are not pages below
    const folded = summaryEl.querySelector("details#results-fold");
    const long = rows.length > LONG_TABLE
      ? h("details#results-fold", { open: folded ? folded.open : false },
        h("summary", { text: `Show all ${rows.length} rows (${cellCount} cell${cellCount === 1 ? "" : "s"}` +
          `${rows.length % cellCount ? "" : `, ${rows.length / cellCount} rows each`}): the plots across cells summarise them` }), table)
      : null;
    clear(summaryEl).append(rows.length ? long || table : h("p.muted", { text: "No results yet." }),
      rows.length ? metricLegend(metrics, defs, "metric-legend") : null);
  }

  function renderCellSelect() {
    const labels = cellLabels();
    const cells = [...labels.keys()].sort((a, b) => a - b);
    if (cell === null || !labels.has(cell)) cell = cells[0] ?? 0;
    cellField.hidden = cells.length <= 1;
    const current = JSON.stringify([...cellSelect.options].map((o) => [o.value, o.textContent]));
    const options = cells.map((c) => [String(c), labels.get(c)]);
    if (current !== JSON.stringify(options)) {
      clear(cellSelect).append(...options.map(([value, text]) => h("option", { value, text })));
    }
    cellSelect.value = String(cell);
  }

  function renderRuns() {
    const mine = runs.filter((r) => r.cell_index === cell);
    const metrics = results?.metrics || [];
    const table = h("table.data#runs-table", null,
      h("caption", { text: `Runs of cell ${cell}${cellLabels().get(cell) ? ` (${cellLabels().get(cell)})` : ""}` }),
      h("thead", null, h("tr", null, ["Run", "Compare", "Status", "Attempt", "Wall time", ...metrics, "Actions"].map((t) =>
        h("th", metrics.includes(t) ? { scope: "col", text: metricHeader(t, defs), title: metricTip(t, defs) }
          : { scope: "col", text: t, dataset: t === "Compare" ? { nosort: "" } : null })))),
      h("tbody", null, mine.map((r) => {
        const d = details.get(r.id);
        const acts = h("td.actions");
        if (r.status === "succeeded") {
          acts.append(h("a.button", { href: `#/runs/${encodeURIComponent(r.id)}/arm`, text: "Arm window",
            "aria-label": `Arm window of run ${r.run_index}` }));
        }
        if (d?.artifacts?.weights) {
          acts.append(h("button", { type: "button", text: "Weights", "aria-label": `Download the weights of run ${r.run_index}`,
            on: { click: () => download(`runs/${encodeURIComponent(r.id)}/weights`, `${r.id}-weights.pt`).catch((e) => flash(e.message)) } }));
        }
        acts.append(h("button", { type: "button", text: "JSON", "aria-label": `Download run ${r.run_index} as JSON`,
          on: { click: () => download(`runs/${encodeURIComponent(r.id)}`, `${r.id}.json`).catch((e) => flash(e.message)) } }));
        const what = `cell ${r.cell_index} run ${r.run_index}`;
        const pick = r.status === "succeeded" ? h("input.select-run", { type: "checkbox", checked: selectedRuns.has(r.id),
          "aria-label": `Select ${what} to compare`, on: { change: (ev) => {
            if (ev.target.checked) selectedRuns.set(r.id, what);
            else selectedRuns.delete(r.id);
            renderRunSelection();
          } } }) : null;
        const progress = r.status === "running" ? runningText(r.progress) : "";
        return h("tr", { dataset: { run: r.id } },
          h("th", { scope: "row", text: String(r.run_index) }),
          h("td", null, pick),
          h("td", null, badge(r.status), progress ? h("span.muted", { text: ` ${progress}` }) : null,
            r.error ? h("details.run-error", null, h("summary", { text: "error" }), h("pre", { text: r.error })) : null),
          h("td.num", { text: `${r.attempt}/${r.max_attempts}` }),
          h("td.num", { text: duration(r.wall_seconds), dataset: { sort: r.wall_seconds ?? "" } }),
          metrics.map((m) => h("td.num", { text: d ? num(d.metrics?.[m]) : "" })),
          acts);
      })));
    clear(runsEl).append(mine.length ? table : h("p.muted", { text: "No runs." }));
    renderRunSelection();
    if (mine.length) sortable(table, runsSort);
    prevButton.hidden = !pageStack.length;
    nextButton.hidden = !nextCursor;
    const first = pageStack.length * RUNS_PAGE;
    pageText.textContent = mine.length && (pageStack.length || nextCursor)
      ? ` runs ${first + 1}–${first + mine.length} of cell ${cell}` : "";
  }

  function renderRunSelection() {
    const n = selectedRuns.size;
    compareRunsButton.disabled = n < MIN_RUNS || n > MAX_RUNS;
    clearRunsButton.hidden = !n;
    runSelectionText.textContent = !n ? `Tick ${MIN_RUNS} to ${MAX_RUNS} succeeded runs (of any cell) to compare them.`
      : `${n} selected: ${[...selectedRuns.values()].join(", ")}${n > MAX_RUNS ? ` (at most ${MAX_RUNS})` : ""}`;
  }

  let drawnKey = null;
  let figuresBusy = false;
  let figuresAgain = false;
  async function loadFigures() {
    if (figuresBusy) {
      figuresAgain = true;
      return;
    }
    figuresBusy = true;
    try {
      do {
        figuresAgain = false;
        const wanted = runs.filter((r) => r.cell_index === cell && r.status === "succeeded").slice(0, MAX_DETAILS);
        const missing = wanted.filter((r) => !details.has(r.id));
        if (missing.length) {
          figuresNote.textContent = `Loading ${missing.length} run(s)…`;
          await pool(missing, 4, async (r) => {
            try {
              details.set(r.id, await api.run(r.id, ctrl.signal));
            } catch (exc) {
              if (exc.name !== "AbortError") console.warn(`run ${r.id}: ${exc.message}`);
            }
          });
          if (stopped) return;
          renderRuns();
        }
        const loaded = wanted.map((r) => details.get(r.id)).filter(Boolean);
        const key = `${cell}:${loaded.map((d) => d.id).join(",")}`;
        if (key === drawnKey) continue; // the same runs: the figures stand
        drawnKey = key;
        const figs = figuresFor(loaded);
        figuresNote.textContent = loaded.length
          ? `From ${loaded.length} succeeded run(s) of cell ${cell} (${cellLabels().get(cell)})${wanted.length === MAX_DETAILS ? ` (the first ${MAX_DETAILS})` : ""}.`
          : "Figures appear when runs have succeeded.";
        clear(figuresEl);
        drawn = figs.map(figureElement);
        for (const f of drawn) figuresEl.append(f.el);
        for (const f of drawn) f.draw();
        if (!figs.length && loaded.length) figuresNote.textContent += " This protocol's runs have no series to draw.";
      } while (figuresAgain && !stopped);
    } finally {
      figuresBusy = false;
    }
  }

  let lastRefresh = 0;
  let refreshTimer = null;
  async function refresh() {
    clearTimeout(refreshTimer);
    refreshTimer = null;
    lastRefresh = Date.now();
    try {
      if (cell === null) renderCellSelect(); // the first cell, before its runs are asked for
      const [res, page] = await Promise.all([api.results(id),
        api.runs(id, { cell, limit: RUNS_PAGE, cursor: pageCursor })]);
      if (stopped) return;
      results = res;
      runs = page.items;
      nextCursor = page.next_cursor;
      renderSummary();
      renderCellSelect();
      renderRuns();
      loadFigures();
    } catch (exc) {
      if (!stopped) flash(`Could not load the results: ${exc.message}`);
    }
  }
  function scheduleRefresh() {
    if (refreshTimer) return;
    refreshTimer = setTimeout(refresh, Math.max(0, 1500 - (Date.now() - lastRefresh)));
  }

  async function follow() {
    while (!stopped && !TERMINAL.has(exp.status)) {
      try {
        const next = await waitExperiment(id, exp.version, document.hidden ? 5 : 20, ctrl.signal);
        if (stopped) return;
        if (next) {
          exp = next;
          renderHead();
          annotations.show(exp);
          scheduleRefresh();
        }
      } catch (exc) {
        if (exc.name === "AbortError" || stopped) return;
        await new Promise((r) => setTimeout(r, 2000));
      }
    }
    if (!stopped) scheduleRefresh();
  }

  const onResize = () => {
    clearTimeout(onResize.timer);
    onResize.timer = setTimeout(() => {
      drawn.forEach((f) => f.draw());
      across.redraw();
      parallel.redraw();
    }, 150);
  };
  window.addEventListener("resize", onResize);

  renderHead();
  const definitions = api.protocol(exp.protocol).then((p) => {
    defs = new Map((p.metric_definitions || []).map((d) => [d.name, d]));
    groupLabel = p.group_label || groupLabel;
  }).catch(() => {}); // a protocol the server no longer knows: the tables keep their bare names
  await Promise.all([refresh(), definitions]);
  if (defs.size && !stopped) {
    renderSummary();
    if (results) {
      across.update(results, true);
      parallel.update(results, true);
    }
    renderRuns();
  }
  follow();
  return () => {
    stopped = true;
    ctrl.abort();
    clearTimeout(refreshTimer);
    window.removeEventListener("resize", onResize);
  };
}

export { mean };
