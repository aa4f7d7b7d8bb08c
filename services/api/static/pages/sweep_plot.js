// The experiment page's views across cells, from GET /experiments/{id}/results:
//   - each metric against the parameter the cells vary (a sweep, or a protocol with several cells):
//     mean ± std over the runs at x = the cell's value; when several parameters vary, one line per value
//     of the others; a parameter that is not a number: x is the cell, by label;
//   - with groups (e.g. per target, haea-robots): per cell, the mean over the groups (per run, then
//     mean ± std over the runs), and a strip plot of the groups' means per cell.

import { color, dotPlot, mean, plot, std } from "../charts.js";
import { clear, h, meanStd, short } from "../dom.js";

/** The cells of a summary in order: [{cell, label, params, rows}]. */
export function cellsOf(results) {
  const byCell = new Map();
  for (const row of results?.rows || []) {
    if (!byCell.has(row.cell)) byCell.set(row.cell, { cell: row.cell, label: row.label, params: row.params || {}, rows: [] });
    byCell.get(row.cell).rows.push(row);
  }
  return [...byCell.values()].sort((a, b) => a.cell - b.cell);
}

/** The parameters whose value differs between cells, and which of them are numbers in every cell. */
export function variedParams(cells) {
  const keys = [...new Set(cells.flatMap((c) => Object.keys(c.params)))];
  const varied = keys.filter((k) => new Set(cells.map((c) => JSON.stringify(c.params[k]))).size > 1);
  const numeric = varied.filter((k) => cells.every((c) => Number.isFinite(c.params[k])));
  return { varied, numeric };
}

/**
 * A metric of one cell as {mean, std, n} over its runs: with several groups (targets), each run's mean over
 * the groups first (the runs' `values` are in run order in every group); with one row, the row's own stat.
 */
export function cellStat(cell, metric) {
  const stats = cell.rows.map((r) => r.metrics?.[metric]).filter(Boolean);
  if (!stats.length) return null;
  if (stats.length === 1) return stats[0];
  const lists = stats.map((s) => s.values || []);
  const runs = Math.min(...lists.map((v) => v.length));
  const perRun = [];
  for (let r = 0; r < runs; r++) {
    const m = mean(lists.map((v) => v[r]).filter((x) => x !== null));
    if (Number.isFinite(m)) perRun.push(m);
  }
  return { mean: perRun.length ? mean(perRun) : null, std: perRun.length ? std(perRun) : null, n: perRun.length };
}

function hasGroups(cells) {
  return cells.some((c) => c.rows.length > 1);
}

/** The lines of a metric against the varied parameter: {xlabel, xticks?, lines: [{label, x, mean, std}]}. */
export function sweepLines(cells, metric) {
  const { varied, numeric } = variedParams(cells);
  if (!numeric.length) {
    return { xlabel: "cell", xticks: cells.map((c, i) => ({ value: i, label: c.label })),
      lines: [{ label: metric, x: cells.map((_, i) => i), stats: cells.map((c) => cellStat(c, metric)) }] };
  }
  const count = (k) => new Set(cells.map((c) => c.params[k])).size;
  const xKey = numeric.reduce((best, k) => (count(k) > count(best) ? k : best), numeric[0]);
  const others = varied.filter((k) => k !== xKey);
  const lines = new Map();
  for (const c of cells) {
    const label = others.map((k) => `${k.split(".").pop()}=${short(c.params[k])}`).join(" ") || metric;
    if (!lines.has(label)) lines.set(label, { label, x: [], stats: [] });
    lines.get(label).x.push(c.params[xKey]);
    lines.get(label).stats.push(cellStat(c, metric));
  }
  for (const line of lines.values()) {
    const order = line.x.map((_, i) => i).sort((a, b) => line.x[a] - line.x[b]);
    line.x = order.map((i) => line.x[i]);
    line.stats = order.map((i) => line.stats[i]);
  }
  return { xlabel: xKey, lines: [...lines.values()] };
}

/** [lo, hi] of the x values with 6% room on each side (the end points' error bars stay inside the box). */
function padded(xs) {
  const lo = Math.min(...xs);
  const hi = Math.max(...xs);
  const pad = hi > lo ? 0.06 * (hi - lo) : 1;
  return [lo - pad, hi + pad];
}

function sweepSeries(lines) {
  return lines.flatMap((line, j) => {
    const m = line.stats.map((s) => (Number.isFinite(s?.mean) ? s.mean : null));
    const sd = line.stats.map((s) => (Number.isFinite(s?.std) ? s.std : 0));
    return [
      { type: "errorbars", x: line.x, lo: m.map((v, i) => (v === null ? null : v - sd[i])),
        hi: m.map((v, i) => (v === null ? null : v + sd[i])), color: color(j), width: 1.2 },
      { type: "line", x: line.x, y: m, color: color(j), width: 1.8 },
      { type: "scatter", x: line.x, y: m, color: color(j), radius: 3.5 },
    ];
  });
}

/** The groups' means of a metric as dots around each cell's x (a deterministic jitter, golden-ratio steps). */
function stripDots(cells, metric) {
  const x = [];
  const y = [];
  cells.forEach((c, i) => c.rows.forEach((r, g) => {
    x.push(i + 0.5 * (((g * 0.618034) % 1) - 0.5));
    y.push(r.metrics?.[metric]?.mean ?? null);
  }));
  return { type: "scatter", x, y, color: "#8c8c8c", radius: 2.5, alpha: 0.85 };
}

function figure(id, title, caption, legend, extra = null) {
  const canvas = h("canvas.chart", { id, role: "img", "aria-label": `${title}. ${caption}` });
  const el = h("figure.figure", null, h("h3", { text: title }), extra, canvas,
    legend?.length ? h("ul.legend", { "aria-label": `${title}: legend` }, legend.map((l) =>
      h("li", null, h("span.swatch", { style: `--c:${l.color}` }), l.label))) : null,
    h("figcaption", { text: caption }));
  return { el, canvas };
}

/**
 * The "Across cells" section: acrossCells(container, {header(metric), tip(metric), groupLabel (or a function
 * giving it)}) -> {update(results, force), redraw()}. The container is hidden for a single cell without groups.
 */
export function acrossCells(container, { header = (m) => m, tip = () => "", groupLabel = "group" } = {}) {
  let drawn = [];
  let lastKey = null;
  let stripMetric = null;

  function update(results, force = false) {
    const key = JSON.stringify([results?.metrics, results?.rows]);
    if (key === lastKey && !force) return;
    lastKey = key;
    const cells = cellsOf(results);
    const metrics = results?.metrics || [];
    const grouped = hasGroups(cells);
    container.hidden = !(cells.length > 1 || grouped) || !metrics.length;
    drawn = [];
    clear(container);
    if (container.hidden) return;
    const groupWord = (typeof groupLabel === "function" ? groupLabel() : groupLabel) || "group";

    if (cells.length > 1) {
      const figs = h("div.figures#sweep-plots");
      const { varied } = variedParams(cells);
      container.append(h("h3", { text: varied.length ? `Against ${varied.join(" × ")}` : "Per cell" }),
        h("p.hint", { text: `Mean ± std over the runs of each cell${grouped ? `, of each run's mean over the ${groupWord}s` : ""}.` }),
        figs);
      metrics.forEach((metric, i) => {
        const sweep = sweepLines(cells, metric);
        const legend = sweep.lines.length > 1 ? sweep.lines.map((l, j) => ({ label: l.label, color: color(j) })) : null;
        const { el, canvas } = figure(`sweep-plot-${i}`, header(metric),
          `${tip(metric) || metric}: against ${sweep.xlabel}${sweep.lines.length > 1 ? ", one line per value of the other parameters" : ""}.`,
          legend);
        canvas.classList.add("sweep-plot");
        canvas.dataset.metric = metric;
        figs.append(el);
        drawn.push(() => plot(canvas, { xlabel: sweep.xlabel, ylabel: header(metric), xticks: sweep.xticks,
          xlim: sweep.xticks ? [-0.5, cells.length - 0.5] : padded(sweep.lines.flatMap((l) => l.x)),
          series: sweepSeries(sweep.lines) }));
      });
    }

    if (grouped) {
      const table = h("table.data.results#per-cell-table", null,
        h("caption", { text: `Per cell: each run's mean over its ${groupWord}s, then mean ± std over the runs (n runs in the tooltip)` }),
        h("thead", null, h("tr", null, h("th", { scope: "col", text: "Cell" }), h("th.num", { scope: "col", text: `${groupWord}s` }),
          metrics.map((m) => h("th.num", { scope: "col", text: header(m), title: tip(m) })))),
        h("tbody", null, cells.map((c) => h("tr", null, h("th", { scope: "row", text: c.label }),
          h("td.num", { text: String(c.rows.length) }),
          metrics.map((m) => {
            const st = cellStat(c, m);
            return h("td.num", { text: st ? meanStd(st) : "—", title: st ? `n = ${st.n}` : "no value" });
          })))));
      if (!metrics.includes(stripMetric)) stripMetric = metrics[0];
      const select = h("select#strip-metric", null, metrics.map((m) => h("option", { value: m, text: m })));
      select.value = stripMetric;
      const { el, canvas } = figure("strip-plot", `Per ${groupWord}`,
        `Each dot: one ${groupWord}'s mean over the runs, per cell; the bar: the cell's mean over the ${groupWord}s ± std over the runs.`,
        [{ label: `one ${groupWord}`, color: "#8c8c8c" }, { label: "mean over them ± std", color: color(0) }],
        h("div.toolbar", null, h("label", { for: "strip-metric", text: "Metric" }), select));
      const drawStrip = () => {
        dotPlot(canvas, { categories: cells.map((c) => c.label), ylabel: header(stripMetric), series: [
          { label: "mean", color: color(0), mean: cells.map((c) => cellStat(c, stripMetric)?.mean ?? null),
            std: cells.map((c) => cellStat(c, stripMetric)?.std ?? null) }],
        before: [stripDots(cells, stripMetric)] });
      };
      select.addEventListener("change", () => {
        stripMetric = select.value;
        drawStrip();
      });
      container.append(h("h3", { text: `Over the ${groupWord}s` }), h("div.table-wrap", null, table),
        h("div.figures", null, el));
      drawn.push(drawStrip);
    }
    redraw();
  }

  function redraw() {
    for (const draw of drawn) draw();
  }
  return { update, redraw };
}
