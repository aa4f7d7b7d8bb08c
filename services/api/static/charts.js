// Figures drawn on <canvas>: lines, bands, scatter, histograms, with axes and nice ticks.
// plot(canvas, {title, xlabel, ylabel, series, xlim, ylim, xticks, cursor}) draws at the canvas's CSS size
// times devicePixelRatio. Series: {type: "line"|"band"|"scatter"|"bars"|"errorbars"|"vline"|"hline", x, y, y2,
// lo, hi, color, width, dash, alpha, radius, label}. xticks: [{value, label, label2, span}] for a categorical
// x axis (label2: a second line of labels, each over `span` ticks; a label may be [long, shorter, …]).
// dotPlot(): means ± std of several series over categories (experiments per cell), side by side.
// xinteger / yinteger: integer ticks (x: by default when every x is an integer); ticks and labels: axes.js.

import { LINE, categoryLayout, cut, integerValues, niceTicks, sameNumber, tickLabels, widen } from "./axes.js";
import { svgCanvas } from "./svgcontext.js";

export { niceTicks };
const FONT = "11px system-ui, sans-serif";

export const PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
  "#7f7f7f", "#bcbd22"];

export function color(i) {
  return PALETTE[((i % PALETTE.length) + PALETTE.length) % PALETTE.length];
}

/** Size the canvas's backing store to its CSS box (HiDPI); returns [ctx, width, height] in CSS pixels. */
export function prepare(canvas, cssHeight) {
  const dpr = window.devicePixelRatio || 1;
  const width = Math.max(120, Math.round(canvas.clientWidth || canvas.parentElement?.clientWidth || 480));
  const height = Math.round(cssHeight ?? (canvas.clientHeight || width * 0.6));
  if (canvas.width !== Math.round(width * dpr) || canvas.height !== Math.round(height * dpr)) {
    canvas.width = Math.round(width * dpr);
    canvas.height = Math.round(height * dpr);
  }
  canvas.style.height = `${height}px`;
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  return [ctx, width, height];
}

/** prepare(), then the canvas cleared to the plot background; returns {ctx, W, H, fg, muted, grid} (theme colours). */
export function startCanvas(canvas, cssHeight) {
  const [ctx, W, H] = prepare(canvas, cssHeight);
  const css = getComputedStyle(canvas.themeOf ?? canvas); // an SVG stand-in (svgcontext.js): its real canvas
  const colour = (name, fallback) => css.getPropertyValue(name).trim() || fallback;
  ctx.clearRect(0, 0, W, H);
  ctx.fillStyle = colour("--plot-bg", "#fff");
  ctx.fillRect(0, 0, W, H);
  return { ctx, W, H, fg: colour("--fg", "#222"), muted: colour("--muted", "#777"), grid: colour("--grid", "#e5e5e5") };
}

function extent(series, key) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const s of series) {
    if (s.type === (key === "x" ? "hline" : "vline")) continue;
    const arrays = key === "x" ? [s.x] : [s.y, s.y2, s.lo, s.hi];
    if (s.type === "vline" && key === "x") arrays.splice(0, 1, [s.value]);
    if (s.type === "hline" && key === "y") arrays.splice(0, 2, [s.value]);
    for (const arr of arrays) {
      if (!arr) continue;
      for (const v of arr) {
        if (v === null || v === undefined || !Number.isFinite(v)) continue;
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
    }
    if (s.type === "bars" && key === "y") lo = Math.min(lo, 0);
  }
  return [lo, hi];
}

const BASE_HEIGHT = new WeakMap(); // a canvas's own height, before plot() made it taller for rotated labels
const DRAWN = new WeakMap(); // a canvas -> {fig, W, H}: the figure last drawn on it and its size before any growth

/** Draw a figure; returns the transform {sx, sy, box} (for cursors and hit tests). */
export function plot(canvas, fig) {
  if (!BASE_HEIGHT.has(canvas)) BASE_HEIGHT.set(canvas, canvas.clientHeight || undefined);
  const start = startCanvas(canvas, fig.height ?? BASE_HEIGHT.get(canvas));
  const { ctx, W, fg, muted, grid } = start;
  let { H } = start;
  DRAWN.set(canvas, { fig, W, H });
  const series = fig.series || [];
  let [x0, x1] = fig.xlim || extent(series, "x");
  let [y0, y1] = fig.ylim || extent(series, "y");
  if (!Number.isFinite(x0)) [x0, x1] = [0, 1];
  if (!Number.isFinite(y0)) [y0, y1] = [0, 1];
  if (sameNumber(x0, x1)) [x0, x1] = [x0 - 1, x1 + 1];
  [y0, y1] = widen(y0, y1, fig.yinteger);
  if (!fig.ylim) {
    const pad = (y1 - y0) * 0.05;
    y0 -= pad;
    y1 += pad;
  }
  const xInteger = fig.xinteger ?? integerValues(series, ["x"]);

  // the margins from what the labels need: the y ticks' width on the left, the x labels' lines below
  ctx.font = FONT;
  const top = fig.title ? 26 : 12;
  const yTicks = (bottom) => niceTicks(y0, y1, Math.max(2, Math.floor((bottom - top) / 40)), fig.yinteger);
  const widestY = (ticks) => Math.max(0, ...tickLabels(ticks).map((t) => ctx.measureText(t).width));
  const box = { left: 0, right: W - 14, top, bottom: H - 40 };
  box.left = Math.max(46, widestY(yTicks(box.bottom)) + 9 + (fig.ylabel ? 18 : 0));
  const twoLines = (fig.xticks || []).some((t) => t.label2);
  const below = 4 + (twoLines ? LINE + 3 : 0) + (fig.xlabel ? 18 : 4);
  let layout = null;
  let every = 1; // label every n-th category (only when even rotated labels would touch)
  if (fig.xticks?.length) {
    const values = fig.xticks.map((t) => t.value);
    const gap = values.length > 1 ? Math.min(...values.slice(1).map((v, i) => Math.abs(v - values[i]))) || 1 : 1;
    const spacing = (gap / (x1 - x0)) * (box.right - box.left);
    layout = categoryLayout(ctx, fig.xticks.map((t) => t.label), spacing - 6, 0.4 * H);
    if (layout.mode === "rotated") {
      every = Math.max(1, Math.ceil((LINE + 1) / (spacing * Math.SQRT1_2)));
      // the first label reaches left of its tick: move the box's left edge so that it stays on the canvas
      const f = (values[0] - x0) / (x1 - x0);
      if (f < 1) box.left = Math.max(box.left, (layout.reach[0] + 2 - f * box.right) / (1 - f));
    }
  }
  if (layout?.mode === "rotated" && fig.height === undefined && layout.height > 2 * LINE) {
    H += Math.round(layout.height - 2 * LINE); // taller rather than a flat plot: the plot keeps its height
    startCanvas(canvas, H);
    ctx.font = FONT;
  }
  box.bottom = H - Math.max(twoLines ? 54 : 40, (layout ? layout.height : LINE) + below);
  const sx = (x) => box.left + ((x - x0) / (x1 - x0)) * (box.right - box.left);
  const sy = (y) => box.bottom - ((y - y0) / (y1 - y0)) * (box.bottom - box.top);

  // grid and ticks
  ctx.lineWidth = 1;
  ctx.strokeStyle = grid;
  ctx.fillStyle = muted;
  const vertical = (px) => {
    ctx.beginPath();
    ctx.moveTo(px, box.top);
    ctx.lineTo(px, box.bottom);
    ctx.stroke();
  };
  if (layout) {
    fig.xticks.forEach((t, i) => {
      const px = Math.round(sx(t.value)) + 0.5;
      vertical(px);
      if (i % every) return;
      if (layout.mode === "flat") {
        ctx.textAlign = "center";
        ctx.textBaseline = "top";
        layout.lines[i].forEach((line, k) => ctx.fillText(line, px, box.bottom + 4 + k * LINE));
      } else {
        ctx.save();
        ctx.translate(px, box.bottom + 6);
        ctx.rotate(layout.angle);
        ctx.textAlign = "right";
        ctx.textBaseline = "middle";
        ctx.fillText(layout.lines[i][0], 0, 0);
        ctx.restore();
      }
    });
    // a second line of labels, each over the `span` categories it groups (e.g. a cell over its targets)
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    for (const t of fig.xticks) {
      if (!t.label2) continue;
      const span = t.span || 1;
      const mid = sx(t.value + (span - 1) / 2);
      ctx.fillText(fit(ctx, t.label2, Math.abs(sx(t.value + span) - sx(t.value)) - 6), mid, box.bottom + 5 + layout.height);
    }
  } else {
    const ticks = niceTicks(x0, x1, Math.max(2, Math.floor((box.right - box.left) / 80)), xInteger);
    const labels = tickLabels(ticks);
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    ticks.forEach((t, i) => {
      const px = Math.round(sx(t)) + 0.5;
      vertical(px);
      ctx.fillText(labels[i], px, box.bottom + 4);
    });
  }
  ctx.textAlign = "right";
  ctx.textBaseline = "middle";
  const ticks = yTicks(box.bottom);
  const labels = tickLabels(ticks);
  ticks.forEach((t, i) => {
    const py = Math.round(sy(t)) + 0.5;
    ctx.beginPath();
    ctx.moveTo(box.left, py);
    ctx.lineTo(box.right, py);
    ctx.stroke();
    ctx.fillText(labels[i], box.left - 5, py);
  });
  ctx.strokeStyle = muted;
  ctx.strokeRect(box.left + 0.5, box.top + 0.5, box.right - box.left, box.bottom - box.top);

  // labels
  ctx.fillStyle = fg;
  ctx.textAlign = "center";
  ctx.textBaseline = "bottom";
  if (fig.xlabel) ctx.fillText(fit(ctx, fig.xlabel, W - 8), (box.left + box.right) / 2, H - 4);
  if (fig.title) {
    ctx.font = "600 12px system-ui, sans-serif";
    ctx.textBaseline = "top";
    ctx.fillText(fig.title, (box.left + box.right) / 2, 6);
    ctx.font = FONT;
  }
  if (fig.ylabel) {
    ctx.save();
    ctx.translate(12, (box.top + box.bottom) / 2);
    ctx.rotate(-Math.PI / 2);
    ctx.textBaseline = "middle";
    ctx.fillText(fit(ctx, fig.ylabel, box.bottom - box.top), 0, 0);
    ctx.restore();
  }

  ctx.save();
  ctx.beginPath();
  ctx.rect(box.left, box.top, box.right - box.left, box.bottom - box.top);
  ctx.clip();
  for (const s of series) drawSeries(ctx, s, sx, sy, box, [y0, y1]);
  if (fig.cursor !== undefined && fig.cursor !== null) {
    ctx.strokeStyle = fg;
    ctx.setLineDash([]);
    ctx.lineWidth = 1;
    ctx.beginPath();
    ctx.moveTo(sx(fig.cursor), box.top);
    ctx.lineTo(sx(fig.cursor), box.bottom);
    ctx.stroke();
  }
  ctx.restore();
  return { sx, sy, box, xlim: [x0, x1], ylim: [y0, y1] };
}

/**
 * The figure last plot()ted on the canvas drawn again as an SVG document (a string; null before any plot()): the
 * same size, theme and layout, as vector paths and <text> (svgcontext.js).
 */
export function chartSVG(canvas) {
  const drawn = DRAWN.get(canvas);
  if (!drawn) return null;
  const target = svgCanvas(drawn.W, drawn.H, canvas);
  plot(target, drawn.fig);
  return target.svg();
}

function drawSeries(ctx, s, sx, sy, box, ylim) {
  const col = s.color || "#1f77b4";
  ctx.globalAlpha = s.alpha ?? 1;
  ctx.setLineDash(s.dash || []);
  ctx.lineWidth = s.width ?? 1.5;
  ctx.strokeStyle = col;
  ctx.fillStyle = col;
  if (s.type === "band") {
    ctx.globalAlpha = s.alpha ?? 0.2;
    ctx.beginPath();
    let started = false;
    for (let i = 0; i < s.x.length; i++) {
      if (!Number.isFinite(s.y[i])) continue;
      if (!started) ctx.moveTo(sx(s.x[i]), sy(s.y[i]));
      else ctx.lineTo(sx(s.x[i]), sy(s.y[i]));
      started = true;
    }
    for (let i = s.x.length - 1; i >= 0; i--) if (Number.isFinite(s.y2[i])) ctx.lineTo(sx(s.x[i]), sy(s.y2[i]));
    ctx.closePath();
    ctx.fill();
  } else if (s.type === "line") {
    ctx.beginPath();
    let pen = false;
    const n = s.upto !== undefined ? Math.min(s.upto, s.x.length) : s.x.length;
    for (let i = 0; i < n; i++) {
      const y = s.y[i];
      if (y === null || y === undefined || !Number.isFinite(y)) {
        pen = false;
        continue;
      }
      if (!pen) ctx.moveTo(sx(s.x[i]), sy(y));
      else ctx.lineTo(sx(s.x[i]), sy(y));
      pen = true;
    }
    ctx.stroke();
  } else if (s.type === "scatter") {
    const r = s.radius ?? 2.5;
    for (let i = 0; i < s.x.length; i++) {
      if (!Number.isFinite(s.x[i]) || !Number.isFinite(s.y[i])) continue;
      ctx.beginPath();
      ctx.arc(sx(s.x[i]), sy(s.y[i]), r, 0, 2 * Math.PI);
      ctx.fill();
    }
  } else if (s.type === "bars") {
    // x: bin left edges (+ one right edge at the end), y: heights
    for (let i = 0; i < s.y.length; i++) {
      const left = sx(s.x[i]);
      const right = sx(s.x[i + 1]);
      const top = sy(s.y[i]);
      ctx.fillRect(left + 0.5, top, Math.max(1, right - left - 1), sy(Math.max(ylim[0], 0)) - top);
    }
  } else if (s.type === "errorbars") {
    // a vertical bar from lo to hi at each x, with caps (± std around a mean)
    const cap = s.cap ?? 4;
    ctx.beginPath();
    for (let i = 0; i < s.x.length; i++) {
      if (![s.x[i], s.lo[i], s.hi[i]].every(Number.isFinite)) continue;
      if (sameNumber(s.lo[i], s.hi[i])) continue; // no spread (or float noise of equal values): no bar
      const px = sx(s.x[i]);
      ctx.moveTo(px, sy(s.lo[i]));
      ctx.lineTo(px, sy(s.hi[i]));
      ctx.moveTo(px - cap, sy(s.lo[i]));
      ctx.lineTo(px + cap, sy(s.lo[i]));
      ctx.moveTo(px - cap, sy(s.hi[i]));
      ctx.lineTo(px + cap, sy(s.hi[i]));
    }
    ctx.stroke();
  } else if (s.type === "vline") {
    ctx.beginPath();
    ctx.moveTo(sx(s.value), box.top);
    ctx.lineTo(sx(s.value), box.bottom);
    ctx.stroke();
  } else if (s.type === "hline") {
    ctx.beginPath();
    ctx.moveTo(box.left, sy(s.value));
    ctx.lineTo(box.right, sy(s.value));
    ctx.stroke();
  }
  ctx.globalAlpha = 1;
  ctx.setLineDash([]);
}

/** The first of the label's forms (a string or [long, shorter, …]) that fits `room` pixels, else the last cut. */
function fit(ctx, label, room) {
  const forms = [label].flat().map(String);
  return forms.find((f) => ctx.measureText(f).width <= room) ?? cut(ctx, forms[forms.length - 1], room);
}

/**
 * Means with ± std error bars, one colour per series, side by side over categories:
 * dotPlot(canvas, {title, ylabel, xlabel, categories, series: [{label, color, mean: [], std: []}], before}).
 * categories: [label] or [{label, label2, span}] (label2: a second line over the next `span` categories).
 * `before`: plot() series drawn first, in the same coordinates (category i at x = i).
 * A missing mean (null) is a gap. Returns plot()'s transform.
 */
export function dotPlot(canvas, { categories, series: groups, before = [], ...fig }) {
  const k = groups.length;
  const width = Math.min(0.7, 0.18 * k);
  const offset = (j) => (k === 1 ? 0 : -width / 2 + (j * width) / (k - 1));
  const series = [...before]; // e.g. a strip of single values under the means
  groups.forEach((g, j) => {
    const x = categories.map((_, i) => i + offset(j));
    const mean = categories.map((_, i) => (Number.isFinite(g.mean[i]) ? g.mean[i] : null));
    const sd = categories.map((_, i) => (Number.isFinite(g.std?.[i]) ? g.std[i] : 0));
    series.push({ type: "errorbars", x, lo: mean.map((m, i) => (m === null ? null : m - sd[i])),
      hi: mean.map((m, i) => (m === null ? null : m + sd[i])), color: g.color, width: 1.2 });
    series.push({ type: "scatter", x, y: mean, color: g.color, radius: 3.5 });
  });
  return plot(canvas, { ...fig, series, xlim: [-0.6, categories.length - 0.4],
    xticks: categories.map((c, i) => (typeof c === "object" ? { ...c, value: i } : { value: i, label: c })) });
}

/** Histogram bins of finite values: {edges, counts}. */
export function histogram(values, bins) {
  const v = values.filter((x) => Number.isFinite(x));
  if (!v.length) return { edges: [0, 1], counts: [0] };
  let lo = Math.min(...v);
  let hi = Math.max(...v);
  if (lo === hi) {
    lo -= 0.5;
    hi += 0.5;
  }
  const n = bins || Math.min(40, Math.max(5, Math.ceil(Math.sqrt(v.length))));
  const width = (hi - lo) / n;
  const counts = new Array(n).fill(0);
  for (const x of v) counts[Math.min(n - 1, Math.floor((x - lo) / width))] += 1;
  const edges = Array.from({ length: n + 1 }, (_, i) => lo + i * width);
  return { edges, counts };
}

export function median(values) {
  const v = values.filter((x) => Number.isFinite(x)).sort((a, b) => a - b);
  if (!v.length) return NaN;
  const m = v.length >> 1;
  return v.length % 2 ? v[m] : (v[m - 1] + v[m]) / 2;
}

export function mean(values) {
  const v = values.filter((x) => Number.isFinite(x));
  return v.length ? v.reduce((a, b) => a + b, 0) / v.length : NaN;
}

/** Sample std (ddof 1); exactly 0 for equal values (their mean can leave a 1e-17 residue). */
export function std(values) {
  const v = values.filter((x) => Number.isFinite(x));
  if (v.length < 2 || v.every((x) => x === v[0])) return 0;
  const m = mean(v);
  return Math.sqrt(v.reduce((a, b) => a + (b - m) ** 2, 0) / (v.length - 1));
}

/** Pad series to a common length by carrying the last value forward (a search that stopped early). */
export function padCarry(arrays) {
  const n = Math.max(0, ...arrays.map((a) => a.length));
  return arrays.map((a) => (a.length ? Array.from({ length: n }, (_, i) => a[Math.min(i, a.length - 1)]) : []));
}

/** Column-wise mean and std of equal-length arrays. */
export function columnStats(arrays) {
  const n = arrays.length ? arrays[0].length : 0;
  const m = [];
  const s = [];
  for (let i = 0; i < n; i++) {
    const col = arrays.map((a) => a[i]);
    m.push(mean(col));
    s.push(std(col));
  }
  return { mean: m, std: s };
}
