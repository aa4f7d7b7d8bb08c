// Compare: experiments side by side (#/compare?ids=a,b[,…], GET /compare). The experiments as columns,
// the spec fields that differ with each one's value, the aligned rows (cell label, group, metric:
// mean ± std (n) per experiment, Δ vs the first), and per metric a dot plot of the means with ± std
// error bars across the experiments, per cell and group.

import { api, download } from "../api.js";
import { color, dotPlot, plot } from "../charts.js";
import { append, badge, clear, flash, h, num, short } from "../dom.js";
import { sortable } from "../sortable.js";
import { chartButtons, metricHeader } from "./experiment.js";
import { tagChips } from "./experiments.js";

const MAX_CATEGORIES = 40; // cells × groups drawn in one plot; the table has them all

/** Dotted paths of nested objects, as motionlearn/report/compare.py's flatten: {"set": {"a.b": 1}} -> {"set.a.b": 1}. */
export function flatten(value, prefix = "", out = {}) {
  if (value && typeof value === "object" && !Array.isArray(value) && Object.keys(value).length) {
    for (const [key, inner] of Object.entries(value)) flatten(inner, prefix ? `${prefix}.${key}` : key, out);
  } else if (prefix) {
    out[prefix] = value;
  }
  return out;
}

/** "target=0 x=80.18 y=-199.8" (a row's group), "" for none; `compact`: only its first entry. */
export function groupText(group, compact = false) {
  if (!group || typeof group !== "object") return "";
  const entries = Object.entries(group);
  return (compact ? entries.slice(0, 1) : entries).map(([k, v]) => `${k}=${short(v)}`).join(" ");
}

/** A cell label and shorter forms for a narrow plot: "haea.population=5 haea.bits=8", "population=5 bits=8",
 * "5 / 8" (the values alone only where the axis title names the fields: `cellKeys`). */
export function labelForms(label) {
  const text = String(label ?? "");
  const parts = text.split(" ").map((p) => p.split("="));
  if (!parts.every((p) => p.length === 2)) return [text];
  const last = parts.map(([k, v]) => [k.split(".").pop(), v]);
  return [...new Set([text, last.map(([k, v]) => `${k}=${v}`).join(" "), last.map(([, v]) => v).join(" / ")])];
}

/** "population / bits": the fields of a cell label, in the order labelForms' shortest form gives their values. */
export function cellKeys(label) {
  const parts = String(label ?? "").split(" ").map((p) => p.split("="));
  return parts.every((p) => p.length === 2) ? parts.map(([k]) => k.split(".").pop()).join(" / ") : "";
}

function statText(v) {
  if (!v) return "—";
  return `${num(v.mean)} ± ${num(v.std)} (${v.n})`;
}

function deltaText(d) {
  if (d === null || d === undefined) return "—";
  return d > 0 ? `+${num(d)}` : num(d);
}

const TEST_WORDS = { "paired t interval, Wilcoxon signed-rank p": "Wilcoxon", "Welch t interval and p": "Welch" };

/** "Δ [lo, hi] p=… Welch" (the test's 95 % interval and p; "!" below 5 runs a side), as `motionlearn compare`. */
function deltaCell(d, test) {
  const text = deltaText(d);
  if (!test || !test.ci95) return h("td.num", { text: text + (test?.warning ? " !" : ""), dataset: { sort: d ?? "" } });
  const p = test.p === null ? "—" : (test.p >= 1e-3 ? String(Number(test.p.toPrecision(2))) : test.p.toExponential(1));
  const word = TEST_WORDS[test.test] || test.test;
  return h("td.num.delta", { dataset: { sort: d ?? "", test: word, p: test.p ?? "", paired: String(test.paired) },
    title: `${test.test}${test.paired ? " (the runs paired by index: the same seed)" : " (other seeds: unpaired)"}, n = ${test.n}` +
      (test.warning ? `; ${test.warning}` : ""),
    text: `${text} [${num(test.ci95[0])}, ${num(test.ci95[1])}] p=${p} ${word}${test.warning ? " !" : ""}` });
}

export async function mount(root, { query }) {
  const ids = (query.get("ids") || "").split(",").map((s) => s.trim()).filter(Boolean);
  clear(root).append(h("p.crumbs", null, h("a", { href: "#/", text: "Experiments" }), " / compare"),
    h("h1", { text: "Compare experiments" }), h("p.loading", { text: "Loading…" }));
  if (ids.length < 2) {
    root.querySelector(".loading").replaceWith(h("div.error-box", { role: "alert" },
      "Select two to ten experiments in the list to compare them (", h("a", { href: "#/", text: "Experiments" }), ")."));
    return null;
  }
  const data = await api.compare(ids);
  const exps = data.experiments;
  // each metric's unit for the plots' y axes (GET /protocols/{name}: the glossary); a protocol the server no
  // longer knows leaves the bare name
  const defs = new Map();
  await Promise.all([...new Set(exps.map((e) => e.protocol))].map((name) => api.protocol(name).then((p) => {
    for (const d of p.metric_definitions || []) if (!defs.has(d.name)) defs.set(d.name, d);
  }).catch(() => {})));
  const names = exps.map((e) => e.name || e.id);
  const flat = exps.map((e) => flatten(e.spec));

  // ---- the experiments as columns
  const head = h("tr", null, h("td"), exps.map((e, i) => h("th", { scope: "col" },
    h("span.swatch", { style: `--c:${color(i)}` }), names[i])));
  const line = (label, cells) => h("tr", null, h("th", { scope: "row", text: label }), cells);
  const experimentsTable = h("table.data#compare-experiments", null,
    h("caption", { text: `${exps.length} experiments; the first is the baseline of Δ` }),
    h("thead", null, head),
    h("tbody", null,
      line("Id", exps.map((e) => h("td", null, h("a", { href: `#/experiments/${encodeURIComponent(e.id)}` }, h("code", { text: e.id }))))),
      line("Protocol", exps.map((e) => h("td", { text: e.protocol }))),
      line("Status", exps.map((e) => h("td", null, badge(e.status)))),
      line("Tags", exps.map((e) => h("td", null, tagChips(e.tags) || h("span.muted", { text: "—" })))),
      line("Runs × seed", exps.map((e) => h("td.num", { text: `${e.spec.runs} runs, seed ${e.spec.seed}` })))));

  // ---- the spec fields that differ
  const diffs = data.differences || [];
  const differencesEl = diffs.length
    ? h("table.data#compare-differences", null,
      h("caption", { text: `${diffs.length} spec field${diffs.length === 1 ? "" : "s"} differ` }),
      h("thead", null, h("tr", null, h("th", { scope: "col", text: "Field" }), names.map((n) => h("th", { scope: "col", text: n })))),
      h("tbody", null, diffs.map((path) => h("tr", { dataset: { field: path } },
        h("th", { scope: "row" }, h("code", { text: path })),
        flat.map((f) => h("td", { text: path in f ? JSON.stringify(f[path]) : "(not set)" }))))))
    : h("p.muted#compare-differences", { text: "The specs are the same." });

  // ---- the aligned rows
  const rows = data.rows || [];
  const metrics = [...new Set(rows.map((r) => r.metric))];
  const metricSelect = h("select#compare-metric", null, h("option", { value: "", text: "all metrics" }),
    metrics.map((m) => h("option", { value: m, text: m })));
  metricSelect.value = metrics.length > 1 ? metrics[0] : ""; // one metric at a time keeps the table short
  const rowsWrap = h("div.table-wrap");
  const sortState = { index: null, dir: "asc" };
  function renderRows() {
    const shown = rows.filter((r) => !metricSelect.value || r.metric === metricSelect.value);
    const table = h("table.data.results#compare-rows", null,
      h("caption", { text: "Mean ± std (n) over each experiment's succeeded runs, aligned by cell and group; Δ: mean minus the first's, [its 95 % interval], p and the test" }),
      h("thead", null, h("tr", null,
        ["Cell", "Group", "Metric"].map((t) => h("th", { scope: "col", text: t })),
        names.map((n) => h("th.num", { scope: "col", text: n })),
        names.slice(1).map((n) => h("th.num", { scope: "col", text: `Δ ${n} [95 % CI] p` })))),
      h("tbody", null, shown.map((r) => h("tr", null,
        h("td", { text: r.label ?? "" }),
        h("td", { text: r.over_groups ? "mean over its groups" : groupText(r.group) }),
        h("td", null, h("code", { text: r.metric })),
        r.values.map((v) => h("td.num", { text: statText(v), dataset: { sort: v?.mean ?? "" } })),
        r.difference.slice(1).map((d, i) => deltaCell(d, (r.tests || [])[i + 1]))))));
    const used = [...new Set(shown.flatMap((r) => (r.tests || []).filter((t) => t && t.ci95).map((t) => t.test)))];
    const few = shown.some((r) => (r.tests || []).some((t) => t && t.warning));
    const notes = h("ul.muted#compare-tests", null,
      used.map((t) => h("li", { text: `${TEST_WORDS[t] || t}: ${t}` + (t.startsWith("paired") ? " (the runs paired by index: the same seed)" : " (other seeds: unpaired)") })),
      few ? h("li.warn", { text: "! fewer than 5 runs on a side: the interval is wide and the test has little power" }) : null);
    append(clear(rowsWrap), [shown.length ? table : h("p.muted", { text: "No results to compare yet." }), shown.length ? notes : null]);
    if (shown.length) sortable(table, sortState);
  }
  metricSelect.addEventListener("change", renderRows);

  // rows line up when two experiments have the same cell label and group (a target of another seed is another
  // group); the rows over a cell's groups (over_groups) line up whatever the seed
  const aligned = rows.filter((r) => r.values.filter(Boolean).length > 1).length;
  const alignNote = rows.length && !aligned
    ? h("p.error-box#compare-note", { role: "note", text: "No result lines up across these experiments: their cells or " +
      "groups differ (another protocol or another sweep), so there is no Δ." })
    : null;

  // ---- per metric, a dot plot across the experiments per cell (and group)
  const plots = metrics.map((metric, m) => {
    const mine = rows.filter((r) => r.metric === metric);
    const shown = mine.slice(0, MAX_CATEGORIES);
    const multiCell = new Set(mine.map((r) => r.label)).size > 1;
    // one category per (cell, group): the group's first value on the first line, the cell under its groups
    const categories = shown.map((r, i) => {
      const first = r.group && Object.values(r.group).length ? short(Object.values(r.group)[0]) : "";
      const starts = multiCell && (i === 0 || shown[i - 1].label !== r.label);
      let span = 1;
      while (starts && i + span < shown.length && shown[i + span].label === r.label) span++;
      return { label: first || (multiCell ? "" : metric), label2: starts ? labelForms(r.label) : "", span };
    });
    if (!multiCell || categories.every((c) => !c.label)) {
      categories.forEach((c, i) => Object.assign(c, { label: multiCell ? shown[i].label : groupText(shown[i].group, true) || metric, label2: "" }));
    }
    const groupKey = shown.find((r) => r.group && Object.keys(r.group).length)?.group;
    const keys = cellKeys(shown[0]?.label);
    const xlabel = multiCell && categories.some((c) => c.label2)
      ? `${Object.keys(groupKey || {})[0] || "group"} within each cell` + (keys ? ` (cells: ${keys})` : "") : "";
    const series = exps.map((_, i) => ({ label: names[i], color: color(i),
      mean: shown.map((r) => r.values[i]?.mean ?? null), std: shown.map((r) => r.values[i]?.std ?? null) }));
    const id = `compare-plot-${m}`;
    const caption = `${metric}: mean ± std per ${multiCell ? "cell" : "group"} and experiment` +
      (mine.length > shown.length ? ` (the first ${shown.length} of ${mine.length} rows; the table has them all)` : "");
    const canvas = h("canvas.chart.compare-plot", { id, role: "img", dataset: { metric }, "aria-label": caption });
    const el = h("figure.figure", null, h("h3", null, h("code", { text: metric }), " ", chartButtons(canvas, `compare-${metric}`)), canvas,
      h("ul.legend", { "aria-label": `${metric}: legend` }, names.map((n, i) =>
        h("li", null, h("span.swatch", { style: `--c:${color(i)}` }), n))),
      h("figcaption", { text: caption }));
    return { el, draw: () => dotPlot(canvas, { categories, series, ylabel: metricHeader(metric, defs), xlabel }) };
  });

  // ---- a metric against a parameter across the experiments (GET /across): each run a point, per value its
  // mean and 95 % interval; the parameters offered: what the specs set or their cells vary
  const acrossX = h("select#across-x");   // filled from the first answer's columns
  const acrossMetric = h("select#across-metric", null, metrics.map((m) => h("option", { value: m, text: m })));
  const acrossCanvas = h("canvas.chart#across-plot", { role: "img", "aria-label": "a metric against a parameter" });
  const acrossNote = h("p.muted#across-note");
  const acrossTable = h("div.table-wrap#across-table");
  let acrossDraw = () => {};
  async function renderAcross() {
    if (!acrossMetric.value) return;
    let result;
    try {
      result = await api.across(ids, acrossX.value || "protocol", acrossMetric.value);
    } catch (e) {
      acrossNote.textContent = e.message;
      acrossDraw = () => {};
      return;
    }
    if (!acrossX.options.length) {
      // the columns x can be; first choice: a parameter the specs differ in, else the first one
      for (const c of result.columns) acrossX.append(h("option", { value: c, text: c.replace(/^param\./, "") }));
      const differing = (data.differences || []).map((d) => d.replace(/^set\./, "param.")).find((d) => result.columns.includes(d));
      const first = differing || result.columns.find((c) => c.startsWith("param.")) || "protocol";
      if (first !== acrossX.value || first !== result.x) {
        acrossX.value = first;
        if (first !== result.x) return renderAcross();
      }
    }
    const vals = result.values;
    const pos = new Map(vals.map((v, i) => [v.x, result.numeric ? Number(v.x) : i]));
    const jitter = (i) => (result.numeric ? 0 : ((i * 37) % 11 - 5) / 60);   // fixed, so a redraw is the same
    const points = result.points.filter((p) => p.value !== null);
    const shown = vals.filter((v) => v.mean !== null);
    const ylabel = metricHeader(result.metric, defs);
    const xlabel = result.x.replace(/^param\./, "");
    acrossDraw = () => plot(acrossCanvas, { xlabel, ylabel,
      xticks: result.numeric ? undefined : vals.map((v, i) => ({ value: i, label: v.x })),
      xlim: result.numeric ? undefined : [-0.5, vals.length - 0.5],
      series: [
        { type: "scatter", x: points.map((p, i) => pos.get(p.x) + jitter(i)), y: points.map((p) => p.value), color: "#999", radius: 2.5, label: "a run" },
        { type: "errorbars", x: shown.map((v) => pos.get(v.x)), lo: shown.map((v) => v.ci95?.[0] ?? v.mean), hi: shown.map((v) => v.ci95?.[1] ?? v.mean), color: color(0), width: 1.6 },
        { type: "scatter", x: shown.map((v) => pos.get(v.x)), y: shown.map((v) => v.mean), color: color(0), radius: 4, label: "mean, 95 % interval" },
      ] });
    acrossDraw();
    acrossNote.textContent = `${points.length} runs of ${ids.length} experiments; grey: a run; blue: the mean with its 95 % t interval.`;
    append(clear(acrossTable), [h("table.data#across-values", null,
      h("thead", null, h("tr", null, [xlabel, "runs", "mean", "95 % interval"].map((t) => h("th", { scope: "col", text: t })))),
      h("tbody", null, vals.map((v) => h("tr", { dataset: { x: v.x } }, h("td", { text: v.x }), h("td.num", { text: String(v.n) }),
        h("td.num", { text: v.mean === null ? "—" : num(v.mean) }),
        h("td.num", { text: v.ci95 ? `[${num(v.ci95[0])}, ${num(v.ci95[1])}]` : "—" })))))]);
  }
  acrossX.addEventListener("change", renderAcross);
  acrossMetric.addEventListener("change", renderAcross);
  const acrossSection = h("section#across", { "aria-labelledby": "across-title" },
    h("h2#across-title", null, "A metric against a parameter ", chartButtons(acrossCanvas, "across")),
    h("div.toolbar", null, h("label", { for: "across-metric", text: "Metric" }), acrossMetric,
      h("label", { for: "across-x", text: "against" }), acrossX),
    h("figure.figure", null, acrossCanvas, h("figcaption", null, acrossNote)), acrossTable);

  append(clear(root), [
    h("p.crumbs", null, h("a", { href: "#/", text: "Experiments" }), " / compare"),
    h("h1", { text: `Compare ${exps.length} experiments` }),
    h("div.table-wrap", null, experimentsTable),
    h("div.actions", null, h("button#dl-compare-csv", { type: "button", text: "Runs CSV (long form)",
      title: "these experiments' runs, one line per run, group and metric (GET /export.csv)",
      on: { click: () => download(`export.csv?ids=${ids.map(encodeURIComponent).join(",")}`, "experiments-runs.csv").catch((e) => flash(e.message)) } })),
    alignNote,
    h("section", { "aria-labelledby": "differences-title" }, h("h2#differences-title", { text: "Spec differences" }),
      diffs.length ? h("div.table-wrap", null, differencesEl) : differencesEl),
    h("section", { "aria-labelledby": "compare-plots-title" }, h("h2#compare-plots-title", { text: "Plots" }),
      plots.length ? h("div.figures#compare-plots", null, plots.map((p) => p.el)) : h("p.muted", { text: "No results yet." })),
    h("section", { "aria-labelledby": "compare-rows-title" }, h("h2#compare-rows-title", { text: "Results side by side" }),
      h("div.toolbar", null, h("label", { for: "compare-metric", text: "Metric" }), metricSelect), rowsWrap),
    acrossSection]);
  renderRows();
  for (const p of plots) p.draw();
  await renderAcross();

  const onResize = () => {
    clearTimeout(onResize.timer);
    onResize.timer = setTimeout(() => { plots.forEach((p) => p.draw()); acrossDraw(); }, 150);
  };
  window.addEventListener("resize", onResize);
  return () => window.removeEventListener("resize", onResize);
}
