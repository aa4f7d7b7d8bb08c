// A recording stand-in for CanvasRenderingContext2D that writes SVG: the subset the charts call (charts.js, axes.js).
// svgCanvas(width, height, themeOf) is a canvas-like object (clientWidth/clientHeight, width/height, style,
// getContext("2d")) that plot() draws on as on a <canvas>; .svg() is then the drawing as an SVG document: paths,
// rects and <text> elements in CSS pixels. Text is measured by a real offscreen canvas with the same font, so the
// layout (margins, cut and rotated labels) is the one the canvas gets. Supported: paths (moveTo, lineTo, arc, rect,
// closePath), fill/stroke (nonzero), fillRect/strokeRect/clearRect of the whole canvas, fillText, measureText,
// save/restore, translate/rotate/scale/setTransform (uniform scales), clip, setLineDash, globalAlpha, lineCap,
// lineJoin and solid colours. Anything else throws (a chart that needs it fails loudly rather than drawing wrong).

const NS = "http://www.w3.org/2000/svg";

const num = (v) => String(Math.round(v * 1000) / 1000);

/** Text for XML: &, <, > (and " in attributes) escaped, characters XML cannot hold dropped. */
export function xmlEscape(text) {
  return String(text)
    .replace(/[^\t\n\r\u0020-\uD7FF\uE000-\uFFFD\u{10000}-\u{10FFFF}]/gu, "")
    .replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;").replace(/"/g, "&quot;");
}

function attributes(attrs) {
  return Object.entries(attrs).filter(([, v]) => v !== null && v !== undefined && v !== "")
    .map(([k, v]) => ` ${k}="${xmlEscape(v)}"`).join("");
}

const multiply = ([a, b, c, d, e, f], [A, B, C, D, E, F]) =>
  [a * A + c * B, b * A + d * B, a * C + c * D, b * C + d * D, a * E + c * F + e, b * E + d * F + f];

const ANCHOR = { left: "start", start: "start", center: "middle", right: "end", end: "end" };

class SVGContext2D {
  constructor(canvas) {
    this.canvas = canvas;
    this.measurer = document.createElement("canvas").getContext("2d"); // metrics of the real text engine
    this.items = []; // {clip, markup}
    this.clips = []; // <clipPath> markup
    this.stack = [];
    this.path = [];
    this.state = { matrix: [1, 0, 0, 1, 0, 0], clip: null, fillStyle: "#000000", strokeStyle: "#000000",
      lineWidth: 1, globalAlpha: 1, dash: [], lineCap: "butt", lineJoin: "miter", font: "10px sans-serif",
      textAlign: "start", textBaseline: "alphabetic" };
  }

  // ---------------------------------------------------------------- state
  get fillStyle() { return this.state.fillStyle; }
  set fillStyle(v) { this.state.fillStyle = this.#colour(v, this.state.fillStyle); }
  get strokeStyle() { return this.state.strokeStyle; }
  set strokeStyle(v) { this.state.strokeStyle = this.#colour(v, this.state.strokeStyle); }
  get lineWidth() { return this.state.lineWidth; }
  set lineWidth(v) { if (Number.isFinite(v) && v > 0) this.state.lineWidth = v; }
  get globalAlpha() { return this.state.globalAlpha; }
  set globalAlpha(v) { if (Number.isFinite(v) && v >= 0 && v <= 1) this.state.globalAlpha = v; }
  get lineCap() { return this.state.lineCap; }
  set lineCap(v) { if (["butt", "round", "square"].includes(v)) this.state.lineCap = v; }
  get lineJoin() { return this.state.lineJoin; }
  set lineJoin(v) { if (["miter", "round", "bevel"].includes(v)) this.state.lineJoin = v; }
  get textAlign() { return this.state.textAlign; }
  set textAlign(v) { if (v in ANCHOR) this.state.textAlign = v; }
  get textBaseline() { return this.state.textBaseline; }
  set textBaseline(v) {
    if (["top", "hanging", "middle", "alphabetic", "ideographic", "bottom"].includes(v)) this.state.textBaseline = v;
  }
  get font() { return this.state.font; }
  set font(v) {
    this.measurer.font = String(v); // the canvas's own parser: an invalid font is ignored, as on a canvas
    this.state.font = this.measurer.font;
  }

  setLineDash(dash) {
    if (dash.some((v) => !Number.isFinite(v) || v < 0)) return;
    this.state.dash = dash.length % 2 ? [...dash, ...dash] : [...dash];
  }
  getLineDash() { return [...this.state.dash]; }

  save() { this.stack.push({ ...this.state, dash: [...this.state.dash] }); }
  restore() { if (this.stack.length) this.state = this.stack.pop(); }

  setTransform(a, b, c, d, e, f) {
    if (typeof a === "object") throw new Error("svgcontext: setTransform(DOMMatrix) is not supported");
    this.state.matrix = [a, b, c, d, e, f];
  }
  resetTransform() { this.state.matrix = [1, 0, 0, 1, 0, 0]; }
  transform(a, b, c, d, e, f) { this.state.matrix = multiply(this.state.matrix, [a, b, c, d, e, f]); }
  translate(x, y) { this.transform(1, 0, 0, 1, x, y); }
  rotate(angle) { this.transform(Math.cos(angle), Math.sin(angle), -Math.sin(angle), Math.cos(angle), 0, 0); }
  scale(x, y) { this.transform(x, 0, 0, y, 0, 0); }

  // ---------------------------------------------------------------- paths (stored in canvas pixels)
  beginPath() { this.path = []; }
  moveTo(x, y) { this.path.push(`M${this.#point(x, y)}`); }
  lineTo(x, y) { this.path.push(`${this.path.length ? "L" : "M"}${this.#point(x, y)}`); }
  closePath() { if (this.path.length) this.path.push("Z"); }
  rect(x, y, w, h) {
    this.moveTo(x, y);
    this.lineTo(x + w, y);
    this.lineTo(x + w, y + h);
    this.lineTo(x, y + h);
    this.closePath();
  }
  arc(x, y, r, start, end, ccw = false) {
    if (r < 0) throw new RangeError("svgcontext: negative radius");
    let sweep = end - start;
    if (!ccw && sweep < 0) sweep = (sweep % (2 * Math.PI)) + 2 * Math.PI;
    if (ccw && sweep > 0) sweep = (sweep % (2 * Math.PI)) - 2 * Math.PI;
    if (Math.abs(sweep) >= 2 * Math.PI) sweep = ccw ? -2 * Math.PI : 2 * Math.PI;
    const at = (angle) => this.#point(x + r * Math.cos(angle), y + r * Math.sin(angle));
    this.path.push(`${this.path.length ? "L" : "M"}${at(start)}`);
    const radius = num(r * this.#scale());
    const flip = this.#det() < 0;
    const pieces = Math.abs(sweep) > Math.PI ? 2 : 1; // an SVG arc between equal end points draws nothing
    for (let k = 1; k <= pieces; k++) {
      const large = Math.abs(sweep) / pieces > Math.PI ? 1 : 0;
      const clockwise = (sweep > 0) !== flip ? 1 : 0;
      this.path.push(`A${radius} ${radius} 0 ${large} ${clockwise} ${at(start + (sweep * k) / pieces)}`);
    }
  }

  clip() {
    const id = `clip${this.clips.length + 1}`;
    const parent = this.state.clip ? ` clip-path="url(#${this.state.clip})"` : ""; // nested: the intersection
    this.clips.push(`<clipPath id="${id}"${parent}><path d="${this.path.join(" ")}"/></clipPath>`);
    this.state.clip = id;
  }

  fill() {
    if (this.path.length) this.#emit("path", { d: this.path.join(" "), ...this.#paint("fill"), stroke: "none" });
  }
  stroke() {
    if (this.path.length) this.#emit("path", { d: this.path.join(" "), fill: "none", ...this.#stroke() });
  }

  fillRect(x, y, w, h) { this.#rectangle(x, y, w, h, { ...this.#paint("fill"), stroke: "none" }); }
  strokeRect(x, y, w, h) { this.#rectangle(x, y, w, h, { fill: "none", ...this.#stroke() }); }

  clearRect(x, y, w, h) {
    const [x0, y0] = this.#apply(x, y);
    const [x1, y1] = this.#apply(x + w, y + h);
    const covers = Math.min(x0, x1) <= 0 && Math.min(y0, y1) <= 0 && Math.max(x0, x1) >= this.canvas.width
      && Math.max(y0, y1) >= this.canvas.height;
    if (!covers) throw new Error("svgcontext: clearRect of part of the canvas is not supported");
    this.items = [];
  }

  // ---------------------------------------------------------------- text
  measureText(text) {
    this.measurer.font = this.state.font;
    this.measurer.textAlign = this.state.textAlign;
    this.measurer.textBaseline = this.state.textBaseline;
    return this.measurer.measureText(text);
  }

  fillText(text, x, y) {
    const value = String(text);
    // SVG viewers differ on dominant-baseline: the canvas's baseline is drawn as an alphabetic one, moved by the
    // distance between the two that the real text engine measures
    this.measurer.font = this.state.font;
    this.measurer.textBaseline = "alphabetic";
    const alphabetic = this.measurer.measureText(value).actualBoundingBoxAscent;
    this.measurer.textBaseline = this.state.textBaseline;
    const shift = alphabetic - this.measurer.measureText(value).actualBoundingBoxAscent;
    const style = document.createElement("span").style;
    style.font = this.state.font;
    const [a, b, c, d, e, f] = this.state.matrix;
    this.#emit("text", { x: num(x), y: num(y + shift), transform: `matrix(${[a, b, c, d, e, f].map(num).join(" ")})`,
      "font-family": style.fontFamily, "font-size": style.fontSize, "font-weight": style.fontWeight === "400" ||
        style.fontWeight === "normal" ? null : style.fontWeight, "font-style": style.fontStyle === "normal" ? null
        : style.fontStyle, "text-anchor": ANCHOR[this.state.textAlign], ...this.#paint("fill") }, xmlEscape(value));
  }

  // ---------------------------------------------------------------- the document
  /** The drawing as an SVG document in CSS pixels (the canvas's backing store scaled back by the viewBox). */
  svg(cssWidth, cssHeight) {
    const body = [];
    let open = null;
    for (const { clip, markup } of this.items) {
      if (clip !== open) {
        if (open) body.push("</g>");
        if (clip) body.push(`<g clip-path="url(#${clip})">`);
        open = clip;
      }
      body.push(markup);
    }
    if (open) body.push("</g>");
    const defs = this.clips.length ? [`<defs>${this.clips.join("")}</defs>`] : [];
    return [`<?xml version="1.0" encoding="UTF-8"?>`,
      `<svg xmlns="${NS}" width="${num(cssWidth)}" height="${num(cssHeight)}" viewBox="0 0 ${this.canvas.width} ${
        this.canvas.height}" stroke-miterlimit="10">`, ...defs, ...body, "</svg>", ""].join("\n");
  }

  // ---------------------------------------------------------------- internals
  #apply(x, y) {
    const [a, b, c, d, e, f] = this.state.matrix;
    return [a * x + c * y + e, b * x + d * y + f];
  }
  #point(x, y) {
    if (!Number.isFinite(x) || !Number.isFinite(y)) throw new RangeError(`svgcontext: point (${x}, ${y})`);
    return this.#apply(x, y).map(num).join(" ");
  }
  #det() {
    const [a, b, c, d] = this.state.matrix;
    return a * d - b * c;
  }
  #scale() { return Math.sqrt(Math.abs(this.#det())); } // a uniform scale's factor (the charts scale uniformly)

  #colour(v, previous) {
    if (typeof v !== "string") throw new Error("svgcontext: only colours (strings) are supported as styles");
    this.measurer.fillStyle = previous;
    this.measurer.fillStyle = v; // the canvas's parser: "#rrggbb" or "rgba(r, g, b, a)"; invalid values ignored
    return this.measurer.fillStyle;
  }
  #paint(kind) {
    const style = kind === "fill" ? this.state.fillStyle : this.state.strokeStyle;
    const rgba = /^rgba\((\d+), (\d+), (\d+), ([\d.e-]+)\)$/.exec(style);
    const colour = rgba ? `#${rgba.slice(1, 4).map((v) => Number(v).toString(16).padStart(2, "0")).join("")}` : style;
    const opacity = (rgba ? Number(rgba[4]) : 1) * this.state.globalAlpha;
    return { [kind]: colour, [`${kind}-opacity`]: opacity < 1 ? num(opacity) : null };
  }
  #stroke() {
    const k = this.#scale();
    const s = this.state;
    return { ...this.#paint("stroke"), "stroke-width": num(s.lineWidth * k),
      "stroke-dasharray": s.dash.length ? s.dash.map((v) => num(v * k)).join(" ") : null,
      "stroke-linecap": s.lineCap === "butt" ? null : s.lineCap, "stroke-linejoin": s.lineJoin === "miter" ? null
        : s.lineJoin };
  }
  #rectangle(x, y, w, h, paint) {
    const [, b, c] = this.state.matrix;
    if (b === 0 && c === 0) {
      const [x0, y0] = this.#apply(x, y);
      const [x1, y1] = this.#apply(x + w, y + h);
      this.#emit("rect", { x: num(Math.min(x0, x1)), y: num(Math.min(y0, y1)), width: num(Math.abs(x1 - x0)),
        height: num(Math.abs(y1 - y0)), ...paint });
      return;
    }
    const corners = [[x, y], [x + w, y], [x + w, y + h], [x, y + h]].map(([px, py]) => this.#point(px, py));
    this.#emit("path", { d: `M${corners.join(" L")} Z`, ...paint });
  }
  #emit(tag, attrs, content = null) {
    const markup = content === null ? `<${tag}${attributes(attrs)}/>` : `<${tag}${attributes(attrs)}>${content}</${tag}>`;
    this.items.push({ clip: this.state.clip, markup });
  }
}

/**
 * A canvas-like object of the given CSS size for plot(): getContext("2d") is an SVG-recording context and
 * themeOf (the real canvas) gives the theme's colours. Its devicePixelRatio-sized backing store is undone by the
 * SVG's viewBox, so the file is in CSS pixels whatever the screen.
 */
export function svgCanvas(cssWidth, cssHeight, themeOf) {
  const canvas = { clientWidth: cssWidth, clientHeight: cssHeight, width: 300, height: 150, style: {}, themeOf,
    parentElement: null };
  const ctx = new SVGContext2D(canvas);
  canvas.getContext = (kind) => {
    if (kind !== "2d") throw new Error(`svgcontext: getContext("${kind}"): only "2d"`);
    return ctx;
  };
  // the size plot() gave it (prepare(): whole CSS pixels, the height maybe grown for rotated labels)
  canvas.svg = () => ctx.svg(Math.round(canvas.width / (window.devicePixelRatio || 1)),
    Number.parseFloat(canvas.style.height) || cssHeight);
  return canvas;
}
