// Axis ticks and their labels for charts.js: nice numeric ticks (integer ticks on an integer axis, a
// constant range widened around its value), labels as short as their value allows and never alike, and
// the layout of categorical labels (each on one line, wrapped at spaces, or rotated; none cut while one fits).

/** Whether a and b differ by float noise only (a mean of equal values: 0.1 + 1e-17), not by data. */
export function sameNumber(a, b) {
  return a === b || Math.abs(a - b) <= 1e-12 * Math.max(Math.abs(a), Math.abs(b));
}

/** A range that is one value (or float noise around one): widened to ± 10 % of it (± 1 at zero, at least ± 1 on an integer axis). */
export function widen(lo, hi, integer = false) {
  if (!sameNumber(lo, hi)) return [lo, hi];
  const c = (lo + hi) / 2;
  const pad = Math.max(c !== 0 ? Math.abs(c) * 0.1 : 1, integer ? 1 : 0);
  return [c - pad, c + pad];
}

/** About `count` ticks on [lo, hi] at 1, 2, 2.5 or 5 times a power of ten (integers only if `integer`). */
export function niceTicks(lo, hi, count = 5, integer = false) {
  if (!Number.isFinite(lo) || !Number.isFinite(hi)) return [];
  [lo, hi] = widen(Math.min(lo, hi), Math.max(lo, hi), integer);
  const raw = (hi - lo) / Math.max(1, count);
  const mag = 10 ** Math.floor(Math.log10(raw));
  const steps = (integer && mag < 10 ? [1, 2, 5, 10] : [1, 2, 2.5, 5, 10]).map((m) => m * mag);
  let step = steps.find((s) => s >= raw) || 10 * mag;
  if (integer) step = Math.max(1, Math.round(step));
  const ticks = [];
  for (let k = Math.ceil(lo / step - 1e-9); k * step <= hi + step * 1e-9; k++) {
    ticks.push(k === 0 ? 0 : Number((k * step).toPrecision(12)));
  }
  return ticks;
}

/** The labels of ticks: each the shortest form of its value (to a millionth of a step), so no two alike. */
export function tickLabels(ticks) {
  const step = ticks.length > 1 ? Math.min(...ticks.slice(1).map((t, i) => t - ticks[i])) : Math.abs(ticks[0] || 1);
  return ticks.map((v) => {
    const a = Math.abs(v);
    const exp = a !== 0 && (a >= 1e5 || a < 1e-3);
    for (let digits = 1; digits <= 15; digits++) {
      const text = exp ? v.toExponential(digits - 1) : String(Number(v.toPrecision(digits)));
      if (Math.abs(Number(text) - v) <= step * 1e-6) return text;
    }
    return String(v);
  });
}

/** Whether every x of the series is an integer (an axis of joints or of generations: integer ticks). */
export function integerValues(series, keys) {
  let any = false;
  for (const s of series) {
    for (const key of keys) {
      for (const v of s[key] || []) {
        if (v === null || v === undefined || !Number.isFinite(v)) continue;
        if (!Number.isInteger(v)) return false;
        any = true;
      }
    }
  }
  return any;
}

export const LINE = 13; // px per line of the 11px labels
const MAX_LINES = 3;
const SLANT = Math.PI / 4; // rotated labels: 45° up to the right, ending at their tick

/** The text cut to `room` px with "…" (when nothing else fits). */
export function cut(ctx, text, room) {
  if (ctx.measureText(text).width <= room) return text;
  let n = text.length;
  while (n > 1 && ctx.measureText(`${text.slice(0, n)}…`).width > room) n--;
  return `${text.slice(0, n)}…`;
}

/** The text in lines of at most `room` px, broken at spaces; null if a word is wider or it needs more than `most` lines. */
function wrap(ctx, text, room, most) {
  const lines = [];
  for (const word of text.split(/\s+/).filter(Boolean)) {
    const joined = lines.length ? `${lines[lines.length - 1]} ${word}` : word;
    if (lines.length && ctx.measureText(joined).width <= room) lines[lines.length - 1] = joined;
    else if (ctx.measureText(word).width <= room) lines.push(word);
    else return null;
  }
  return lines.length <= most ? lines : null;
}

/**
 * How to draw categorical labels `room` px apart, given at most `extent` px below the axis:
 * {mode: "flat", lines: [[line, …] per label], height} — each label's first form that fits on a line, else
 * the first that fits wrapped at spaces — or, when some label fits neither way, {mode: "rotated", lines: [[text]],
 * height, reach: [px left of its tick per label]}: every label at 45°, its longest form that fits the extent.
 * A label is [long, shorter, …] or a string.
 */
export function categoryLayout(ctx, labels, room, extent) {
  const forms = labels.map((l) => [l].flat().map(String));
  const flat = forms.map((f) => {
    const fits = f.find((text) => ctx.measureText(text).width <= room);
    if (fits !== undefined) return [fits];
    for (const text of f) {
      const lines = wrap(ctx, text, room, MAX_LINES);
      if (lines) return lines;
    }
    return null;
  });
  if (flat.every(Boolean)) return { mode: "flat", lines: flat, height: LINE * Math.max(1, ...flat.map((l) => l.length)) };
  const longest = (extent - LINE) / Math.sin(SLANT);
  const texts = forms.map((f) => f.find((text) => ctx.measureText(text).width <= longest) ?? cut(ctx, f.at(-1), longest));
  const widths = texts.map((t) => ctx.measureText(t).width);
  return { mode: "rotated", lines: texts.map((t) => [t]), angle: -SLANT, height: Math.max(...widths) * Math.sin(SLANT) + LINE,
    reach: widths.map((w) => w * Math.cos(SLANT) + LINE / 2) };
}
