// Parallel coordinates of an experiment's cells (GET /experiments/{id}/results): one vertical axis per
// parameter the cells vary and per metric (the cell's mean over its runs; with groups, of each run's mean
// over the groups), one polyline per cell. A numeric axis runs from its lowest to its highest value (low
// at the bottom) with tick labels; a parameter that is not a number in every cell is a categorical axis
// (its values in cell order, evenly spaced). A missing value breaks the cell's line at that axis.

import { niceTicks, tickLabels, widen } from "../axes.js";
import { color, startCanvas } from "../charts.js";
import { clear, h, num, short } from "../dom.js";
import { cellStat, cellsOf, variedParams } from "./sweep_plot.js";

/** The axes: [{name, label, kind: "number"|"category", values: [per cell], lo, hi, ticks?, categories?}]. */
export function parallelAxes(cells, metrics, header = (m) => m) {
  const { varied, numeric } = variedParams(cells);
  const axes = [];
  for (const key of varied) {
    if (numeric.includes(key)) {
      axes.push(numberAxis(key, key, cells.map((c) => c.params[key])));
    } else {
      const text = cells.map((c) => (key in c.params ? short(c.params[key]) : "(not set)"));
      const categories = [...new Set(text)];
      axes.push({ name: key, label: key, kind: "category", categories, values: text.map((t) => categories.indexOf(t)) });
    }
  }
  for (const m of metrics) {
    const values = cells.map((c) => cellStat(c, m)?.mean ?? null);
    if (values.some((v) => Number.isFinite(v))) axes.push(numberAxis(m, header(m), values));
  }
  return axes;
}

/** A numeric axis from the lowest value to the highest (integer ticks when the values are integers). */
function numberAxis(name, label, values) {
  const finite = values.filter((v) => Number.isFinite(v));
  const integer = finite.every(Number.isInteger) && new Set(finite).size > 1; // one value: ± 10 %, not ± 1
  const [lo, hi] = widen(Math.min(...finite), Math.max(...finite), integer);
  let ticks = niceTicks(lo, hi, 4, integer).filter((t) => t >= lo - 1e-12 * Math.abs(hi - lo) && t <= hi + 1e-12 * Math.abs(hi - lo));
  if (ticks.length < 2) ticks = [lo, hi];
  return { name, label, kind: "number", values: values.map((v) => (Number.isFinite(v) ? v : null)), lo, hi, ticks };
}

/** The axis's position of a cell's value in [0, 1] (0: bottom), or null. */
function position(axis, i) {
  const v = axis.values[i];
  if (v === null || v === undefined) return null;
  if (axis.kind === "category") return axis.categories.length > 1 ? v / (axis.categories.length - 1) : 0.5;
  return (v - axis.lo) / (axis.hi - axis.lo);
}

function fitText(ctx, text, room) {
  if (ctx.measureText(text).width <= room) return text;
  let n = text.length;
  while (n > 1 && ctx.measureText(`${text.slice(0, n)}…`).width > room) n--;
  return `${text.slice(0, n)}…`;
}

/** Draw; returns {points: [[x, y] | null per axis] per cell} in CSS pixels (for the hover). */
export function drawParallel(canvas, cells, axes, highlight = null) {
  const { ctx, W, H, fg, muted } = startCanvas(canvas, 340);
  ctx.font = "600 11px system-ui, sans-serif";
  const half = (axis) => (axis ? ctx.measureText(axis.label).width / 2 + 6 : 0);
  const maxHalf = (W - 120) / Math.max(2, axes.length) / 2; // a long name is cut rather than squeeze the others
  const box = { left: Math.max(40, Math.min(maxHalf, half(axes[0]))), right: W - Math.max(70, Math.min(maxHalf, half(axes.at(-1)))),
    top: 44, bottom: H - 18 };
  const gap = axes.length > 1 ? (box.right - box.left) / (axes.length - 1) : 0;
  const ax = (j) => (axes.length > 1 ? box.left + j * gap : (box.left + box.right) / 2);
  const ay = (p) => box.bottom - p * (box.bottom - box.top);
  const room = Math.max(30, (gap || W) - 8);

  // axes: line, name on top, ticks
  ctx.font = "11px system-ui, sans-serif";
  axes.forEach((axis, j) => {
    const x = Math.round(ax(j)) + 0.5;
    ctx.strokeStyle = muted;
    ctx.lineWidth = 1;
    ctx.beginPath();
    ctx.moveTo(x, box.top);
    ctx.lineTo(x, box.bottom);
    ctx.stroke();
    ctx.fillStyle = fg;
    ctx.textAlign = "center";
    ctx.textBaseline = "bottom";
    ctx.font = "600 11px system-ui, sans-serif";
    ctx.fillText(fitText(ctx, axis.label, room), x, box.top - 20);
    ctx.font = "11px system-ui, sans-serif";
    ctx.fillStyle = muted;
    const ticks = axis.kind === "category"
      ? axis.categories.map((c, k) => [c, axis.categories.length > 1 ? k / (axis.categories.length - 1) : 0.5])
      : tickLabels(axis.ticks).map((text, k) => [text, (axis.ticks[k] - axis.lo) / (axis.hi - axis.lo)]);
    ctx.textAlign = "left";
    ctx.textBaseline = "middle";
    for (const [text, p] of ticks) {
      const y = Math.round(ay(p)) + 0.5;
      ctx.beginPath();
      ctx.moveTo(x - 3, y);
      ctx.lineTo(x + 3, y);
      ctx.stroke();
      ctx.fillText(fitText(ctx, text, Math.min(64, room / 2)), x + 5, y);
    }
    ctx.textAlign = "center";
    ctx.textBaseline = "bottom";
    ctx.fillText(axis.kind === "category" ? "categories" : "min–max", x, box.top - 6);
  });

  // one polyline per cell (the highlighted one last, wider)
  const points = cells.map((_, i) => axes.map((axis, j) => {
    const p = position(axis, i);
    return p === null ? null : [ax(j), ay(p)];
  }));
  const order = cells.map((_, i) => i).filter((i) => i !== highlight);
  if (highlight !== null) order.push(highlight);
  for (const i of order) {
    const pts = points[i];
    ctx.strokeStyle = color(i);
    ctx.fillStyle = color(i);
    ctx.globalAlpha = highlight === null || highlight === i ? 0.9 : 0.25;
    ctx.lineWidth = highlight === i ? 3.2 : 1.8;
    ctx.beginPath();
    let pen = false;
    for (const pt of pts) {
      if (!pt) {
        pen = false;
        continue;
      }
      if (pen) ctx.lineTo(pt[0], pt[1]);
      else ctx.moveTo(pt[0], pt[1]);
      pen = true;
    }
    ctx.stroke();
    for (const pt of pts) {
      if (!pt) continue;
      ctx.beginPath();
      ctx.arc(pt[0], pt[1], 3, 0, 2 * Math.PI);
      ctx.fill();
    }
  }
  ctx.globalAlpha = 1;
  return { points };
}

/** The cell whose line passes nearest (x, y): the distance to its segments, within 8 px; else null. */
function nearest(points, x, y) {
  let best = null;
  let bestD = 8;
  points.forEach((pts, i) => {
    for (let j = 0; j + 1 < pts.length; j++) {
      const [a, b] = [pts[j], pts[j + 1]];
      if (!a || !b) continue;
      const dx = b[0] - a[0];
      const dy = b[1] - a[1];
      const t = Math.max(0, Math.min(1, ((x - a[0]) * dx + (y - a[1]) * dy) / (dx * dx + dy * dy || 1)));
      const d = Math.hypot(x - a[0] - t * dx, y - a[1] - t * dy);
      if (d < bestD) [best, bestD] = [i, d];
    }
  });
  return best;
}

/**
 * parallelCoordinates(container, {header(metric)}) -> {update(results, force), redraw()}: the figure in
 * the container, hidden for fewer than two cells.
 */
export function parallelCoordinates(container, { header = (m) => m } = {}) {
  let lastKey = null;
  let draw = () => {};

  function update(results, force = false) {
    const key = JSON.stringify([results?.metrics, results?.rows]);
    if (key === lastKey && !force) return;
    lastKey = key;
    const cells = cellsOf(results);
    const axes = cells.length > 1 ? parallelAxes(cells, results?.metrics || [], header) : [];
    clear(container);
    draw = () => {};
    container.hidden = cells.length < 2 || axes.length < 2;
    if (container.hidden) return;
    const grouped = cells.some((c) => c.rows.length > 1);
    const caption = `One line per cell through its parameters and its metrics' means over the runs${grouped
      ? " (of each run's mean over the groups)" : ""}; each axis from its lowest value (bottom) to its highest.`;
    const canvas = h("canvas.chart#parallel-plot", { role: "img", "aria-label": `Parallel coordinates. ${caption}`,
      dataset: { axes: JSON.stringify(axes.map((a) => a.name)) } });
    const hoverText = h("p.hint#parallel-hover", { "aria-live": "polite", text: "Point at a line to name its cell." });
    container.append(h("h3", { text: "Parallel coordinates" }), h("figure.figure.wide", null, canvas,
      h("ul.legend#parallel-legend", { "aria-label": "Parallel coordinates: legend" }, cells.map((c, i) =>
        h("li", null, h("span.swatch", { style: `--c:${color(i)}` }), c.label))),
      hoverText, h("figcaption", { text: caption })));
    let layout = { points: [] };
    let hovered = null;
    draw = () => {
      layout = drawParallel(canvas, cells, axes, hovered);
    };
    canvas.addEventListener("mousemove", (ev) => {
      const r = canvas.getBoundingClientRect();
      const i = nearest(layout.points, ev.clientX - r.left, ev.clientY - r.top);
      if (i === hovered) return;
      hovered = i;
      canvas.title = i === null ? "" : cells[i].label;
      hoverText.textContent = i === null ? "Point at a line to name its cell."
        : `${cells[i].label}: ${axes.map((a) => `${a.label} ${a.kind === "category" ? a.categories[a.values[i]] : num(a.values[i])}`).join(", ")}`;
      draw();
    });
    canvas.addEventListener("mouseleave", () => {
      if (hovered === null) return;
      hovered = null;
      canvas.title = "";
      draw();
    });
    draw();
  }
  return { update, redraw: () => draw() };
}
