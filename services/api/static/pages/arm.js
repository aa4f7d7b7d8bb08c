// The arm window of one run: the arm moving over simulated time towards a target (click the
// workspace, type x/y, draw a random one, or give the commands), a sequence of the run's targets,
// the motors' positions against their references, and a log of what is executed.
// Trajectories come from POST /runs/{id}/trajectory: the real level-0 simulation of the run's arm.

import { ApiError, api } from "../api.js";
import { color, plot, prepare } from "../charts.js";
import { badge, clear, fixed, flash, h, num } from "../dom.js";

const SPEEDS = [0.1, 0.25, 0.5, 1, 2, 4];
const LOG_EVERY = 0.5; // simulated seconds between state lines in the log
const MAX_LOG_LINES = 400;
const SEQUENCE_PAUSE_MS = 600;

function lastOf(a) {
  return Array.isArray(a) && a.length ? a[a.length - 1] : null;
}

/** The run's own targets, in order: test targets (nn), the protocol's fixed targets (HAEA), pareto's target. */
const SOURCE_TEXT = { record: "the run's HAEA answer", networks: "the networks", haea: "a fresh HAEA search", commands: "given commands", home: "home" };
const sourceText = (source) => SOURCE_TEXT[source] ?? source;

export function runTargets(run) {
  // level 2 (level2-sequence): the run's path, each movement from the pose the last one reached
  const path = run.records?.path;
  if (Array.isArray(path) && path.length) {
    return { kind: "the run's path", list: path.map((p) => [p.x, p.y]), moves: path };
  }
  const tested = run.records?.tested;
  if (Array.isArray(tested) && tested.length) {
    // movements from poses (training.start = random): each test movement replayed from its own start pose
    if (tested.every((t) => Array.isArray(t.start))) {
      return { kind: "test movements from their poses", list: tested.map((t) => [t.x, t.y]),
        moves: tested.map((t) => ({ commands_deg: t.commands, start_deg: t.start })) };
    }
    return { kind: "test targets", list: tested.map((t) => [t.x, t.y]) };
  }
  // HAEA protocols record each target's answer with its exact coordinates (the groups' keys are rounded)
  const answers = run.records?.best;
  if (Array.isArray(answers) && answers.length) {
    return { kind: answers.length > 1 ? "the protocol's targets" : "the protocol's target", list: answers.map((a) => [a.x, a.y]) };
  }
  const groups = (run.groups || []).filter((g) => Number.isFinite(g.key?.x) && Number.isFinite(g.key?.y));
  if (groups.length) return { kind: "the protocol's targets", list: groups.map((g) => [g.key.x, g.key.y]) };
  const target = run.histories?.target;
  if (Array.isArray(target) && target.length === 2) return { kind: "the protocol's target", list: [target] };
  return { kind: "", list: [] };
}

export async function mount(root, { params: [runId] }) {
  clear(root).append(h("h1", { text: "Arm window" }), h("p.muted", { text: "Loading the run…" }));
  const run = await api.run(runId);
  const [exp, home] = await Promise.all([api.experiment(run.experiment_id), api.trajectory(runId, {})]);
  const geometry = home;
  const N = geometry.joints;
  const limit = geometry.joint_limit;
  const hasNetworks = Boolean(run.artifacts?.weights);
  const hasAnswers = Array.isArray(run.records?.best) && run.records.best.length > 0;
  const trained = Array.isArray(run.records?.trained) ? run.records.trained : [];
  const threshold = run.metrics?.threshold_final ?? lastOf(run.histories?.threshold);
  const targets = runTargets(run);
  const reducedMotion = window.matchMedia?.("(prefers-reduced-motion: reduce)").matches;

  let stopped = false;
  let traj = home;
  let time = 0;
  let playing = false;
  let lastTs = null;
  let raf = null;
  let speed = 1;
  let logCursor = 0;
  let events = [];
  let endResolvers = [];
  let sequence = null; // {stop: bool}
  let busy = null; // AbortController of the request in flight

  // ---------------------------------------------------------------- elements
  const armCanvas = h("canvas#arm-canvas.arm-canvas", { tabindex: 0, role: "img",
    "aria-label": "The arm's workspace. Click to choose a target; or use the target fields.",
    "aria-describedby": "arm-state" });
  const armState = h("p.visually-hidden#arm-state", { "aria-live": "polite" });
  const motorsCanvas = h("canvas#motors-canvas.chart", { role: "img",
    "aria-label": "Each motor's angle against time, with its reference (dashed) and the current time (vertical line)" });
  const logEl = h("ol#log.log", { role: "log", "aria-label": "Commands being executed", "aria-live": "polite" });

  const playButton = h("button#play.primary", { type: "button", "aria-pressed": "false", text: "▶ Play" });
  const backButton = h("button#step-back", { type: "button", text: "◀ Step", "aria-label": "Step back one frame" });
  const stepButton = h("button#step", { type: "button", text: "Step ▶", "aria-label": "Step forward one frame" });
  const restartButton = h("button#restart", { type: "button", text: "↺ Restart", "aria-label": "Restart from t = 0" });
  const speedSelect = h("select#speed", null, SPEEDS.map((s) => h("option", { value: String(s), text: `${s}×` })));
  speedSelect.value = "1";
  const slider = h("input#time-slider", { type: "range", min: 0, max: 1000, step: 1, value: 0, "aria-label": "Simulated time" });
  const readout = h("output#time-readout", { for: "time-slider", text: "t = 0.00 s" });

  const solverSelect = h("select#solver", null,
    hasNetworks ? h("option", { value: "networks", text: "the run's trained networks" }) : null,
    hasAnswers ? h("option", { value: "auto", text: "the run's own HAEA answers (a fresh search elsewhere)" }) : null,
    h("option", { value: "haea", text: "a fresh HAEA search (the run's parameters)" }));
  const xInput = h("input#target-x", { type: "number", step: "any", inputmode: "decimal", "aria-describedby": "target-error" });
  const yInput = h("input#target-y", { type: "number", step: "any", inputmode: "decimal", "aria-describedby": "target-error" });
  const targetError = h("p.field-error#target-error", { hidden: true });
  const goButton = h("button#go-target", { type: "submit", text: "Reach" });
  const randomButton = h("button#random-target", { type: "button", text: "Random target" });
  const commandInputs = Array.from({ length: N }, (_, k) => h("input", { id: `cmd-${k}`, type: "number", step: "any",
    min: -limit, max: limit, value: 0, inputmode: "decimal", "aria-describedby": "commands-error commands-help" }));
  const commandsError = h("p.field-error#commands-error", { hidden: true });
  const runCommandsButton = h("button#run-commands", { type: "submit", text: "Execute" });
  const countInput = h("input#sequence-count", { type: "number", min: 1, max: Math.max(1, targets.list.length),
    value: Math.min(10, Math.max(1, targets.list.length)), step: 1 });
  const sequenceButton = h("button#play-sequence", { type: "button", text: `Play ${targets.kind || "targets"}` });
  const stopSequenceButton = h("button#stop-sequence", { type: "button", text: "Stop sequence", disabled: true });
  const showTrained = h("input#show-trained", { type: "checkbox", checked: trained.length > 0 });
  const showTests = h("input#show-tests", { type: "checkbox", checked: targets.list.length > 0 && targets.list.length <= 400 });
  const showTrail = h("input#show-trail", { type: "checkbox", checked: true });
  const info = h("dl.readout#readout");
  const busyEl = h("span.muted#busy", { role: "status", "aria-live": "polite" });
  const motorsLegend = h("ul.legend", { "aria-label": "Motors: legend" },
    Array.from({ length: N }, (_, k) => h("li", null, h("span.swatch", { style: `--c:${color(k)}` }), `joint ${k + 1}`)),
    h("li", null, h("span.swatch.dashed"), "reference (command)"));

  const title = exp.name || `${exp.protocol} experiment`;
  clear(root).append(
    h("p.crumbs", null, h("a", { href: "#/", text: "Experiments" }), " / ",
      h("a", { href: `#/experiments/${encodeURIComponent(exp.id)}`, text: title }), " / ", h("code", { text: runId })),
    h("div.page-head", null, h("h1", { text: "Arm window" }),
      h("p.muted", null, `Run ${run.run_index} of cell ${run.cell_index} · `, badge(run.status),
        ` · ${N} joint${N > 1 ? "s" : ""}, links ${geometry.link_lengths.map((l) => num(l)).join(" / ")} mu, ` +
        `±${num(limit)}°, ${num(geometry.duration)} s at dt ${num(geometry.dt)} s` +
        (hasNetworks ? " · trained networks" : ""))),
    h("div.arm-layout", null,
      h("section.arm-stage", { "aria-label": "Arm" },
        armCanvas, armState,
        h("div.playback", { role: "toolbar", "aria-label": "Playback" },
          playButton, backButton, stepButton, restartButton,
          h("label", { for: "speed", text: "Speed" }), speedSelect,
          slider, readout)),
      h("aside.arm-panel", { "aria-label": "Targets and commands" },
        h("form.panel-block#target-form", { novalidate: true, "aria-label": "Target" },
          h("h2", { text: "Target" }),
          h("div.field", null, h("label", { for: "solver", text: "Commands from" }), solverSelect),
          h("div.inline", null,
            h("label", { for: "target-x", text: "x (mu)" }), xInput,
            h("label", { for: "target-y", text: "y (mu)" }), yInput, goButton),
          targetError,
          h("p.hint", { text: "Or click in the workspace." }),
          randomButton),
        h("form.panel-block#commands-form", { novalidate: true, "aria-label": "Commands" },
          h("h2", { text: "Commands" }),
          h("div.commands", null, commandInputs.map((input, k) =>
            h("span.cmd", null, h("label", { for: input.id, text: `joint ${k + 1} (°)` }), input))),
          h("p.hint#commands-help", { text: `Degrees, each within ±${num(limit)}.` }),
          commandsError, runCommandsButton),
        targets.list.length ? h("div.panel-block", null,
          h("h2", { text: "Sequence" }),
          h("div.inline", null, h("label", { for: "sequence-count", text: `Targets (of ${targets.list.length})` }), countInput),
          h("div.inline", null, sequenceButton, stopSequenceButton)) : null,
        h("div.panel-block", null,
          h("h2", { text: "Movement" }), busyEl, info),
        h("fieldset.panel-block.display", null,
          h("legend", { text: "Show" }),
          trained.length ? h("label", null, showTrained, threshold !== null && threshold !== undefined
            ? ` trained targets and threshold circles (T_H = ${num(threshold)} mu)` : " trained targets") : null,
          targets.list.length ? h("label", null, showTests, ` ${targets.kind}`) : null,
          h("label", null, showTrail, " end-point trail")),
        h("ul.legend.arm-legend", { "aria-label": "Workspace: legend" },
          h("li", null, h("span.swatch", { style: "--c:#e63946" }), "target"),
          h("li", null, h("span.swatch.dashed"), `reach (${num(geometry.reach)} mu)`),
          trained.length ? h("li", null, h("span.swatch", { style: "--c:#2a9d8f" }), "trained target") : null,
          threshold !== null && threshold !== undefined && trained.length
            ? h("li", null, h("span.swatch.band", { style: "--c:#2a9d8f" }), "threshold circle") : null,
          targets.list.length ? h("li", null, h("span.swatch", { style: "--c:#8d99ae" }), targets.kind) : null))),
    h("section.motors", { "aria-labelledby": "motors-title" },
      h("h2#motors-title", { text: "Motors" }), motorsCanvas, motorsLegend),
    h("section", { "aria-labelledby": "log-title" },
      h("div.page-head", null, h("h2#log-title", { text: "Log" }),
        h("button#clear-log", { type: "button", text: "Clear", on: { click: () => clear(logEl) } })),
      logEl));

  // ---------------------------------------------------------------- geometry of the workspace
  let view = null;
  function layoutArm() {
    armCanvas.style.width = "100%";
    const width = Math.min(640, armCanvas.clientWidth || 520);
    armCanvas.style.width = `${width}px`;
    const [ctx, W, H] = prepare(armCanvas, width);
    const R = Math.max(geometry.vision, geometry.reach) * 1.08;
    const scale = Math.min(W, H) / (2 * R);
    view = { ctx, W, H, scale, cx: W / 2, cy: H / 2 };
  }
  const toScreen = ([x, y]) => [view.cx + x * view.scale, view.cy - y * view.scale];
  const toWorld = (px, py) => [(px - view.cx) / view.scale, (view.cy - py) / view.scale];

  function frameIndex(t) {
    const ts = traj.t;
    let lo = 0;
    let hi = ts.length - 1;
    while (lo < hi) {
      const mid = (lo + hi + 1) >> 1;
      if (ts[mid] <= t + 1e-12) lo = mid;
      else hi = mid - 1;
    }
    return lo;
  }

  /** Joint positions at time t, linear between samples. */
  function poseAt(t) {
    const i = frameIndex(t);
    const a = traj.joint_positions[i];
    const j = Math.min(i + 1, traj.t.length - 1);
    if (j === i) return a;
    const f = Math.min(1, Math.max(0, (t - traj.t[i]) / (traj.t[j] - traj.t[i])));
    const b = traj.joint_positions[j];
    return a.map((p, k) => [p[0] + (b[k][0] - p[0]) * f, p[1] + (b[k][1] - p[1]) * f]);
  }

  function drawCross(ctx, [x, y], size, stroke, width = 2) {
    const [px, py] = toScreen([x, y]);
    ctx.strokeStyle = stroke;
    ctx.lineWidth = width;
    ctx.beginPath();
    ctx.moveTo(px - size, py - size);
    ctx.lineTo(px + size, py + size);
    ctx.moveTo(px - size, py + size);
    ctx.lineTo(px + size, py - size);
    ctx.stroke();
  }

  function drawArm() {
    if (!view) layoutArm();
    const { ctx, W, H, scale } = view;
    const css = getComputedStyle(armCanvas);
    const fg = css.getPropertyValue("--fg").trim() || "#222";
    const muted = css.getPropertyValue("--muted").trim() || "#777";
    ctx.clearRect(0, 0, W, H);
    ctx.fillStyle = css.getPropertyValue("--plot-bg").trim() || "#fff";
    ctx.fillRect(0, 0, W, H);
    // rings every quarter of the reach, axes
    ctx.strokeStyle = css.getPropertyValue("--grid").trim() || "#e5e5e5";
    ctx.lineWidth = 1;
    for (let k = 1; k <= 4; k++) {
      ctx.beginPath();
      ctx.arc(view.cx, view.cy, (geometry.reach * k * scale) / 4, 0, 2 * Math.PI);
      ctx.stroke();
    }
    ctx.beginPath();
    ctx.moveTo(0, view.cy);
    ctx.lineTo(W, view.cy);
    ctx.moveTo(view.cx, 0);
    ctx.lineTo(view.cx, H);
    ctx.stroke();
    // reach and vision
    ctx.setLineDash([6, 5]);
    ctx.strokeStyle = muted;
    ctx.lineWidth = 1.2;
    ctx.beginPath();
    ctx.arc(view.cx, view.cy, geometry.reach * scale, 0, 2 * Math.PI);
    ctx.stroke();
    if (geometry.vision > geometry.reach + 1e-9) {
      ctx.setLineDash([2, 6]);
      ctx.beginPath();
      ctx.arc(view.cx, view.cy, geometry.vision * scale, 0, 2 * Math.PI);
      ctx.stroke();
    }
    ctx.setLineDash([]);
    // trained targets and the threshold circles (nn-seeded)
    if (showTrained.checked && trained.length) {
      for (const r of trained) {
        if (r.outcome !== "accepted" || !Number.isFinite(threshold) || threshold <= 0) continue;
        const [px, py] = toScreen([r.x, r.y]);
        ctx.fillStyle = "rgba(42, 157, 143, 0.08)";
        ctx.strokeStyle = "rgba(42, 157, 143, 0.55)";
        ctx.lineWidth = 1;
        ctx.beginPath();
        ctx.arc(px, py, threshold * scale, 0, 2 * Math.PI);
        ctx.fill();
        ctx.stroke();
      }
      for (const r of trained) {
        const [px, py] = toScreen([r.x, r.y]);
        ctx.beginPath();
        ctx.arc(px, py, 3.5, 0, 2 * Math.PI);
        if (r.outcome === "accepted") {
          ctx.fillStyle = "#2a9d8f";
          ctx.fill();
        } else {
          ctx.strokeStyle = "#2a9d8f";
          ctx.lineWidth = 1.2;
          ctx.stroke();
        }
      }
    }
    if (showTests.checked) for (const p of targets.list) drawCross(ctx, p, 3, "#8d99ae", 1.2);
    // trail of the end point
    const i = frameIndex(time);
    if (showTrail.checked && i > 0) {
      ctx.strokeStyle = "rgba(244, 162, 97, 0.9)";
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      for (let k = 0; k <= i; k++) {
        const [px, py] = toScreen(lastOf(traj.joint_positions[k]));
        if (k === 0) ctx.moveTo(px, py);
        else ctx.lineTo(px, py);
      }
      const [ex, ey] = toScreen(lastOf(poseAt(time)));
      ctx.lineTo(ex, ey);
      ctx.stroke();
    }
    // the target
    const pose = poseAt(time);
    const end = lastOf(pose);
    if (traj.target) {
      const [tx, ty] = toScreen(traj.target);
      ctx.strokeStyle = "#e63946";
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      ctx.arc(tx, ty, 8, 0, 2 * Math.PI);
      ctx.stroke();
      drawCross(ctx, traj.target, 6, "#e63946", 2.5);
      const [ex, ey] = toScreen(end);
      ctx.setLineDash([3, 4]);
      ctx.strokeStyle = "#e63946";
      ctx.lineWidth = 1;
      ctx.beginPath();
      ctx.moveTo(ex, ey);
      ctx.lineTo(tx, ty);
      ctx.stroke();
      ctx.setLineDash([]);
    }
    // the arm: links, joints, base, end point
    const linkColor = css.getPropertyValue("--arm").trim() || "#1d3557";
    ctx.lineCap = "round";
    ctx.lineJoin = "round";
    ctx.strokeStyle = linkColor;
    ctx.lineWidth = Math.max(4, Math.min(10, 7 * (view.W / 520)));
    ctx.beginPath();
    pose.forEach((p, k) => {
      const [px, py] = toScreen(p);
      if (k === 0) ctx.moveTo(px, py);
      else ctx.lineTo(px, py);
    });
    ctx.stroke();
    for (let k = 1; k < pose.length - 1; k++) {
      const [px, py] = toScreen(pose[k]);
      ctx.fillStyle = "#fff";
      ctx.strokeStyle = linkColor;
      ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.arc(px, py, 5, 0, 2 * Math.PI);
      ctx.fill();
      ctx.stroke();
    }
    const [bx, by] = toScreen([0, 0]);
    ctx.fillStyle = fg;
    ctx.fillRect(bx - 8, by - 8, 16, 16);
    const [ex, ey] = toScreen(end);
    ctx.fillStyle = "#f4a261";
    ctx.strokeStyle = linkColor;
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.arc(ex, ey, 6, 0, 2 * Math.PI);
    ctx.fill();
    ctx.stroke();
    // time stamp
    ctx.fillStyle = fg;
    ctx.font = "600 13px system-ui, sans-serif";
    ctx.textAlign = "left";
    ctx.textBaseline = "top";
    ctx.fillText(`t = ${time.toFixed(2)} s`, 10, 10);
    ctx.font = "11px system-ui, sans-serif";
    ctx.fillStyle = muted;
    ctx.fillText(`${sourceText(traj.source)}${traj.d_T !== null && traj.d_T !== undefined && time >= traj.duration - 1e-9 ? ` · d_T = ${fixed(traj.d_T, 2)} mu` : ""}`, 10, 28);
  }

  function drawMotors() {
    const x = traj.t;
    let span = 5;
    for (const row of traj.angles_deg) for (const v of row) span = Math.max(span, Math.abs(v));
    for (const c of traj.commands_deg) span = Math.max(span, Math.abs(c));
    span = Math.min(limit * 1.2, span * 1.15);
    const upto = frameIndex(time) + 1;
    const series = [];
    for (let k = 0; k < N; k++) {
      const y = traj.angles_deg.map((row) => row[k]);
      series.push({ type: "hline", value: traj.commands_deg[k], color: color(k), dash: [5, 4], width: 1 });
      series.push({ type: "line", x, y, color: color(k), width: 1, alpha: 0.25 });
      series.push({ type: "line", x, y, color: color(k), width: 2, upto });
    }
    plot(motorsCanvas, { height: 220, xlabel: "time (s)", ylabel: "angle (°)", xlim: [0, traj.duration],
      ylim: [-span, span], series, cursor: time });
  }

  // ---------------------------------------------------------------- the log
  function log(text, kind = "") {
    const li = h(`li${kind ? `.log-${kind}` : ""}`, { text });
    logEl.append(li);
    while (logEl.childElementCount > MAX_LOG_LINES) logEl.firstElementChild.remove();
    logEl.scrollTop = logEl.scrollHeight;
  }
  const deg = (v) => `${v >= 0 ? "+" : ""}${v.toFixed(2)}°`;
  const vec = (a, f = deg) => `[${a.map(f).join(", ")}]`;

  function buildEvents() {
    const ev = [];
    if (traj.source === "home") return ev;
    const where = traj.target ? `target (${fixed(traj.target[0])}, ${fixed(traj.target[1])})` : "no target";
    ev.push({ t: 0, kind: "head", text: `▶ ${where}: commands from ${sourceText(traj.source)}${traj.haea ? ` (HAEA: ${traj.haea.generations} generations, best fitness ${num(traj.haea.best_fitness)})` : ""}` });
    traj.commands_deg.forEach((c, k) => ev.push({ t: 0, text: `t = 0.00 s  joint ${k + 1} ← command ${deg(c)} (reference ${traj.reference[k] >= 0 ? "+" : ""}${traj.reference[k].toFixed(4)})` }));
    for (let s = LOG_EVERY; s < traj.duration - 1e-9; s += LOG_EVERY) {
      const i = frameIndex(s);
      ev.push({ t: traj.t[i], text: `t = ${traj.t[i].toFixed(2)} s  controller u = ${vec(traj.u[i], (v) => v.toFixed(3))}  angles ${vec(traj.angles_deg[i])}` });
    }
    traj.settling_time.forEach((s, k) => {
      if (s !== null && s > 0) ev.push({ t: s, kind: "settle", text: `t = ${s.toFixed(2)} s  joint ${k + 1} settled within 2 % of its command` });
    });
    const last = traj.t.length - 1;
    ev.push({ t: traj.t[last], kind: "end", text: `■ t = ${traj.t[last].toFixed(2)} s  angles ${vec(traj.final_angles_deg)}, end point (${fixed(traj.end_point[0])}, ${fixed(traj.end_point[1])})` +
      (traj.d_T !== null && traj.d_T !== undefined ? `, d_T = ${fixed(traj.d_T, 3)} mu, fitness ${num(traj.fitness)}` : "") });
    ev.sort((a, b) => a.t - b.t);
    return ev;
  }

  function emitLog() {
    while (logCursor < events.length && events[logCursor].t <= time + 1e-9) {
      log(events[logCursor].text, events[logCursor].kind);
      logCursor += 1;
    }
  }

  function seekLog() {
    logCursor = events.findIndex((e) => e.t > time + 1e-9);
    if (logCursor < 0) logCursor = events.length;
  }

  // ---------------------------------------------------------------- readout
  function renderInfo() {
    const rows = [
      ["Commands from", sourceText(traj.source)],
      ["Commands", vec(traj.commands_deg)],
      ["Target", traj.target ? `(${fixed(traj.target[0])}, ${fixed(traj.target[1])}) mu` : "—"],
      ["Final end point", `(${fixed(traj.end_point[0])}, ${fixed(traj.end_point[1])}) mu`],
      ["d_T", traj.d_T !== null && traj.d_T !== undefined ? `${fixed(traj.d_T, 3)} mu` : "—"],
      ["Fitness", traj.fitness !== null && traj.fitness !== undefined ? num(traj.fitness) : "—"],
      ["Settled (2 %)", traj.settling_time.map((s) => (s === null ? "no" : `${s.toFixed(2)} s`)).join(", ")],
    ];
    if (traj.haea) rows.push(["HAEA", `${traj.haea.generations} generations${traj.haea.reached_f_min ? ", met f_min" : ""}`]);
    clear(info).append(...rows.flatMap(([k, v]) => [h("dt", { text: k }), h("dd", { text: v })]));
  }

  function render() {
    drawArm();
    drawMotors();
    slider.value = String(Math.round((1000 * time) / traj.duration));
    readout.textContent = `t = ${time.toFixed(2)} s`;
    emitLog();
  }

  function describeState() {
    const end = lastOf(poseAt(time));
    armState.textContent = `t = ${time.toFixed(2)} s; end point (${fixed(end[0], 1)}, ${fixed(end[1], 1)})` +
      (traj.target ? `; target (${fixed(traj.target[0], 1)}, ${fixed(traj.target[1], 1)})` : "") +
      (time >= traj.duration - 1e-9 && traj.d_T !== null ? `; d_T = ${fixed(traj.d_T, 2)} mu` : "");
  }

  // ---------------------------------------------------------------- playback
  function setPlaying(on) {
    playing = on;
    playButton.textContent = on ? "‖ Pause" : "▶ Play";
    playButton.setAttribute("aria-pressed", String(on));
    if (on) {
      if (time >= traj.duration - 1e-9) restart(false);
      lastTs = null;
      if (!raf) raf = requestAnimationFrame(tick);
    } else {
      describeState();
    }
  }

  function tick(ts) {
    raf = null;
    if (stopped || !playing) return;
    if (lastTs !== null) time = Math.min(traj.duration, time + ((ts - lastTs) / 1000) * speed);
    lastTs = ts;
    render();
    if (time >= traj.duration - 1e-9) {
      setPlaying(false);
      const waiting = endResolvers;
      endResolvers = [];
      waiting.forEach((r) => r());
      return;
    }
    raf = requestAnimationFrame(tick);
  }

  function seek(t) {
    time = Math.max(0, Math.min(traj.duration, t));
    seekLog();
    render();
    describeState();
  }

  function restart(announce = true) {
    time = 0;
    logCursor = 0;
    if (announce) log("↺ replay", "sep");
    render();
  }

  function step(dir) {
    setPlaying(false);
    const i = frameIndex(time);
    const j = Math.max(0, Math.min(traj.t.length - 1, dir > 0 ? i + 1 : (traj.t[i] < time - 1e-9 ? i : i - 1)));
    seek(traj.t[j]);
  }

  function load(next, autoplay = true) {
    traj = next;
    events = buildEvents();
    time = 0;
    logCursor = 0;
    commandInputs.forEach((input, k) => {
      input.value = String(Number(next.commands_deg[k].toFixed(4)));
    });
    if (next.target) {
      xInput.value = String(Number(next.target[0].toFixed(3)));
      yInput.value = String(Number(next.target[1].toFixed(3)));
    }
    renderInfo();
    render();
    if (autoplay && !reducedMotion) setPlaying(true);
    else {
      setPlaying(false);
      describeState();
    }
  }

  function untilEnd() {
    return new Promise((resolve) => endResolvers.push(resolve));
  }

  // ---------------------------------------------------------------- requests
  function showError(exc, fallbackEl) {
    const problems = exc instanceof ApiError ? exc.problems : [];
    let el = fallbackEl;
    if (problems.length) {
      const f = problems[0].field || "";
      if (f.startsWith("commands")) {
        el = commandsError;
        const k = Number(f.split(".")[1]);
        const inputs = Number.isInteger(k) ? [commandInputs[k]] : commandInputs;
        inputs.forEach((i) => i?.setAttribute("aria-invalid", "true"));
      } else if (f.startsWith("target")) {
        el = targetError;
        [xInput, yInput].forEach((i) => i.setAttribute("aria-invalid", "true"));
      }
    }
    el.textContent = exc.message;
    el.hidden = false;
  }

  function clearErrors() {
    for (const el of [targetError, commandsError]) {
      el.hidden = true;
      el.textContent = "";
    }
    for (const el of root.querySelectorAll(".arm-panel [aria-invalid]")) el.removeAttribute("aria-invalid");
  }

  async function simulate(body, errorEl = targetError) {
    if (busy) busy.abort();
    const ctrl = new AbortController();
    busy = ctrl;
    busyEl.textContent = "Simulating…";
    clearErrors();
    try {
      const next = await api.trajectory(runId, body, ctrl.signal);
      if (ctrl.signal.aborted || stopped) return null;
      return next;
    } catch (exc) {
      if (exc.name === "AbortError") return null;
      showError(exc, errorEl);
      return null;
    } finally {
      if (busy === ctrl) {
        busy = null;
        busyEl.textContent = "";
      }
    }
  }

  async function reach(target) {
    stopSequence();
    const next = await simulate({ target, solver: solverSelect.value });
    if (next) load(next);
  }

  // ---------------------------------------------------------------- sequence
  function stopSequence() {
    if (sequence) sequence.stop = true;
    sequence = null;
    sequenceButton.disabled = false;
    stopSequenceButton.disabled = true;
  }

  async function playSequence() {
    stopSequence();
    const mine = { stop: false };
    sequence = mine;
    sequenceButton.disabled = true;
    stopSequenceButton.disabled = false;
    const count = Math.max(1, Math.min(targets.list.length, Number(countInput.value) || 1));
    // a path, or test movements from poses, replay the run's own movements (its commands from its start
    // poses); other targets are solved
    const fetchOne = (i) => targets.moves
      ? api.trajectory(runId, { commands: targets.moves[i].commands_deg, start_deg: targets.moves[i].start_deg,
        target: targets.list[i] })
      : api.trajectory(runId, { target: targets.list[i], solver: solverSelect.value });
    let pending = fetchOne(0);
    for (let i = 0; i < count && !mine.stop; i++) {
      let next;
      try {
        next = await pending;
      } catch (exc) {
        showError(exc, targetError);
        break;
      }
      if (mine.stop || stopped) break;
      if (i + 1 < count) pending = fetchOne(i + 1);
      pending?.catch?.(() => {});
      log(`${targets.kind} ${i + 1}/${count}`, "sep");
      const done = untilEnd();
      load(next, true);
      if (reducedMotion) setPlaying(true);
      await done;
      if (mine.stop || stopped) break;
      await new Promise((r) => setTimeout(r, SEQUENCE_PAUSE_MS));
    }
    if (sequence === mine) stopSequence();
  }

  // ---------------------------------------------------------------- wiring
  playButton.addEventListener("click", () => setPlaying(!playing));
  stepButton.addEventListener("click", () => step(1));
  backButton.addEventListener("click", () => step(-1));
  restartButton.addEventListener("click", () => {
    restart(true);
    setPlaying(true);
  });
  speedSelect.addEventListener("change", () => {
    speed = Number(speedSelect.value);
  });
  slider.addEventListener("input", () => {
    setPlaying(false);
    seek((Number(slider.value) / 1000) * traj.duration);
  });
  armCanvas.addEventListener("click", (ev) => {
    const rect = armCanvas.getBoundingClientRect();
    const [x, y] = toWorld(ev.clientX - rect.left, ev.clientY - rect.top);
    reach([Number(x.toFixed(3)), Number(y.toFixed(3))]);
  });
  armCanvas.addEventListener("keydown", (ev) => {
    if (ev.key === " ") {
      ev.preventDefault();
      setPlaying(!playing);
    } else if (ev.key === "ArrowRight") step(1);
    else if (ev.key === "ArrowLeft") step(-1);
  });
  root.querySelector("#target-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const x = Number(xInput.value);
    const y = Number(yInput.value);
    if (xInput.value.trim() === "" || yInput.value.trim() === "" || !Number.isFinite(x) || !Number.isFinite(y)) {
      targetError.textContent = "Give x and y as numbers (mu).";
      targetError.hidden = false;
      return;
    }
    reach([x, y]);
  });
  randomButton.addEventListener("click", async () => {
    stopSequence();
    const next = await simulate({ random: true, solver: solverSelect.value });
    if (next) load(next);
  });
  root.querySelector("#commands-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    stopSequence();
    const commands = commandInputs.map((i) => (i.value.trim() === "" ? NaN : Number(i.value)));
    if (commands.some((c) => !Number.isFinite(c))) {
      commandsError.textContent = "Every joint needs a command in degrees.";
      commandsError.hidden = false;
      return;
    }
    const next = await simulate(traj.target ? { commands, target: traj.target } : { commands }, commandsError);
    if (next) load(next);
  });
  sequenceButton.addEventListener("click", playSequence);
  stopSequenceButton.addEventListener("click", stopSequence);
  for (const box of [showTrained, showTests, showTrail]) box.addEventListener("change", () => drawArm());
  const onResize = () => {
    clearTimeout(onResize.timer);
    onResize.timer = setTimeout(() => {
      layoutArm();
      render();
    }, 120);
  };
  window.addEventListener("resize", onResize);

  // ---------------------------------------------------------------- start
  layoutArm();
  load(home, false);
  log(`Run ${runId}: ${N}-joint arm, reach ${num(geometry.reach)} mu. ` +
    (targets.list.length ? `Playing the first of ${targets.list.length} ${targets.kind}.` : "Click in the workspace to choose a target."), "sep");
  if (targets.list.length) {
    const move = targets.moves?.[0];   // the run's own first movement, from its start pose
    const first = await simulate(move ? { commands: move.commands_deg, start_deg: move.start_deg, target: targets.list[0] }
      : { target: targets.list[0], solver: solverSelect.value });
    if (first && !stopped) load(first, true);
  }

  return () => {
    stopped = true;
    playing = false;
    if (raf) cancelAnimationFrame(raf);
    if (busy) busy.abort();
    if (sequence) sequence.stop = true;
    window.removeEventListener("resize", onResize);
    endResolvers.forEach((r) => r());
  };
}
