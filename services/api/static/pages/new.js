// New experiment: pick a protocol, edit its parameters in a form generated from the JSON Schema
// of RunConfig (GET /protocols: schemas + each protocol's base config and cells), see the spec,
// load / save it as JSON, see its estimate (runs, cells, worst-case CPU time; Submit disabled over the
// service's limits: estimate.js), submit. A sweep: one row per swept key (sweep_form.js). The API's 422
// problems are shown at the fields they name.

import { api } from "../api.js";
import { clear, flash, h, num, sameValue, saveFile, short, uniqueId } from "../dom.js";
import { estimator } from "./estimate.js";
import { sweepEditor } from "./sweep_form.js";

const GROUP_ORDER = ["robot", "controller", "controller_genes", "sim", "sensors", "targets", "sequence", "fitness", "haea",
  "network", "training", "seeded"];
const GROUP_TITLES = {
  robot: "Robot (arm and motors)",
  controller: "Fuzzy controller",
  controller_genes: "Controller as HAEA genes (haea-controller)",
  sequence: "Level 2 path (level2-sequence, level2-learned)",
  sim: "Simulation",
  sensors: "Sensors",
  targets: "Targets",
  fitness: "Fitness",
  haea: "HAEA (genetic search)",
  network: "Networks",
  training: "Training and test",
  seeded: "Seeded loop (nn-seeded)",
};
const ALL_CELLS = "__all__";
const OTHER = "__other__";

let cache = null;
async function protocols() {
  if (!cache) cache = api.protocols();
  try {
    return await cache;
  } catch (exc) {
    cache = null;
    throw exc;
  }
}

// ---------------------------------------------------------------- schema helpers

function resolver(root) {
  return function resolve(node) {
    let n = node || {};
    while (n.$ref) n = root.$defs[n.$ref.split("/").pop()] || {};
    if (n.allOf && n.allOf.length === 1) return { ...resolve(n.allOf[0]), ...n, allOf: undefined };
    if (Array.isArray(n.oneOf) && n.oneOf.length > 1) return variants(n.oneOf.map(resolve), n);
    return n;
  };
}

/** A union of groups told apart by a const field (the network group's learners: its `learner`) as one group: the
 * tag as a choice of its consts, the fields every variant has, then each variant's own, named so. */
function variants(branches, node) {
  if (!branches.every((b) => b.properties)) return node;
  const tag = Object.keys(branches[0].properties).find((k) => branches.every((b) => b.properties[k]?.const !== undefined));
  if (!tag) return node;
  const consts = branches.map((b) => b.properties[tag].const);
  const first = branches[0].properties[tag];
  const properties = { [tag]: { type: "string", enum: consts, default: first.default ?? consts[0], description: first.description } };
  for (const key of Object.keys(branches[0].properties)) {
    if (key !== tag && branches.every((b) => key in b.properties)) properties[key] = branches[0].properties[key];
  }
  branches.forEach((b, i) => {
    for (const [key, sub] of Object.entries(b.properties)) {
      if (key in properties) continue;
      properties[key] = { ...sub, description: `${consts[i]} only: ${sub.description || ""}`.trim() };
    }
  });
  return { type: "object", title: node.title, description: node.description, properties };
}

/** {node, nullable}: the non-null branch of an anyOf [X, null]. */
function unwrap(resolve, node) {
  const n = resolve(node);
  if (Array.isArray(n.anyOf)) {
    const branches = n.anyOf.map(resolve);
    const nonNull = branches.filter((b) => b.type !== "null");
    const nullable = branches.length !== nonNull.length;
    if (nonNull.length === 1) return { node: { ...nonNull[0], description: n.description, title: n.title }, nullable };
    return { node: { type: "json", description: n.description, title: n.title }, nullable };
  }
  return { node: n, nullable: false };
}

function kindOf(resolve, node) {
  if (Array.isArray(node.enum)) return "enum";
  if (node.const !== undefined) return "enum";
  if (node.type === "integer" || node.type === "number") return "number";
  if (node.type === "boolean") return "boolean";
  if (node.type === "string") return "text";
  if (node.type === "object" && node.properties) return "object";
  if (node.type === "array") {
    const items = node.prefixItems ? node.prefixItems.map(resolve) : [resolve(node.items)];
    if (items.every((i) => i.type === "number" || i.type === "integer")) return "list";
  }
  return "json";
}

function rangeText(node) {
  const parts = [];
  if (node.minimum !== undefined) parts.push(`≥ ${num(node.minimum)}`);
  if (node.exclusiveMinimum !== undefined) parts.push(`> ${num(node.exclusiveMinimum)}`);
  if (node.maximum !== undefined) parts.push(`≤ ${num(node.maximum)}`);
  if (node.exclusiveMaximum !== undefined && node.exclusiveMaximum < 1e15) parts.push(`< ${num(node.exclusiveMaximum)}`);
  if (node.type === "integer") parts.push("integer");
  if (node.minItems !== undefined && node.minItems === node.maxItems) parts.push(`${node.minItems} values`);
  return parts.join(", ");
}

function parseNumber(raw) {
  const text = raw.trim();
  if (text === "") return "";
  const v = Number(text);
  return Number.isFinite(v) ? v : text;
}

function getPath(obj, path) {
  let node = obj;
  for (const part of path.split(".")) {
    if (node === null || node === undefined || typeof node !== "object") return undefined;
    node = node[part];
  }
  return node;
}

// ---------------------------------------------------------------- editors: {el, input, get(), set(v), path}

function editor(resolve, path, rawNode, base, onInput) {
  const { node, nullable } = unwrap(resolve, rawNode);
  const kind = kindOf(resolve, node);
  const id = `f-${path.replace(/[^a-z0-9]+/gi, "-")}-${uniqueId("e")}`;
  let input;
  let get;
  let set;
  if (kind === "enum") {
    const values = node.enum || [node.const];
    input = h("select", { id }, values.map((v) => h("option", { value: JSON.stringify(v), text: String(v) })));
    if (nullable) input.prepend(h("option", { value: "null", text: "none (null)" }));
    get = () => JSON.parse(input.value);
    set = (v) => {
      input.value = JSON.stringify(v ?? null);
    };
  } else if (kind === "number") {
    input = h("input", { id, type: "text", inputmode: "decimal", autocomplete: "off", spellcheck: "false",
      placeholder: nullable ? "none (null)" : "" });
    get = () => {
      const v = parseNumber(input.value);
      return v === "" && nullable ? null : v;
    };
    set = (v) => {
      input.value = v === null || v === undefined ? "" : String(v);
    };
  } else if (kind === "boolean") {
    input = h("input", { id, type: "checkbox" });
    get = () => input.checked;
    set = (v) => {
      input.checked = Boolean(v);
    };
  } else if (kind === "text") {
    input = h("input", { id, type: "text", autocomplete: "off", placeholder: nullable ? "none (null)" : "" });
    get = () => (input.value === "" && nullable ? null : input.value);
    set = (v) => {
      input.value = v ?? "";
    };
  } else if (kind === "list") {
    input = h("input", { id, type: "text", autocomplete: "off", spellcheck: "false",
      placeholder: nullable ? "none (null): comma-separated numbers" : "comma-separated numbers" });
    get = () => {
      const text = input.value.trim();
      if (text === "") return nullable ? null : [];
      return text.split(/[,\s]+/).filter(Boolean).map(parseNumber);
    };
    set = (v) => {
      input.value = Array.isArray(v) ? v.join(", ") : "";
    };
  } else if (kind === "object") {
    // a whole object as one value (an axis of the protocol, e.g. robot.plant)
    const subs = Object.entries(node.properties).map(([key, sub]) =>
      editor(resolve, `${path}.${key}`, sub, base?.[key], onInput));
    const el = h("div.subfields", null, subs.map((s) =>
      h("span.subfield", null, h("label", { for: s.input.id, text: s.path.split(".").pop() }), s.el)));
    return {
      el, input: subs[0]?.input, path,
      get: () => Object.fromEntries(subs.map((s) => [s.path.split(".").pop(), s.get()])),
      set: (v) => subs.forEach((s) => s.set(v?.[s.path.split(".").pop()])),
    };
  } else {
    input = h("textarea", { id, rows: 2, spellcheck: "false", placeholder: nullable ? "null" : "JSON" });
    get = () => {
      const text = input.value.trim();
      if (text === "") return nullable ? null : text;
      try {
        return JSON.parse(text);
      } catch {
        return text; // the API says what is wrong with it
      }
    };
    set = (v) => {
      input.value = v === undefined || (v === null && nullable) ? "" : JSON.stringify(v);
    };
  }
  input.dataset.path = path;
  input.addEventListener("input", onInput);
  input.addEventListener("change", onInput);
  set(base);
  return { el: input, input, get, set, path, node, nullable, kind };
}

// ---------------------------------------------------------------- the page

export async function mount(root, { query }) {
  clear(root).append(h("h1", { text: "New experiment" }), h("p.muted", { text: "Loading the protocols…" }));
  const data = await protocols();
  const byName = Object.fromEntries(data.protocols.map((p) => [p.name, p]));
  const schema = data.schemas.run_config;
  const specSchema = data.schemas.experiment_spec;
  const resolve = resolver(schema);

  let fields = []; // {path, get, set, base, axis?, el, input, wrap, errorEl}
  let groups = {}; // group name -> {el, summary, errorEl}
  let protocol = null;
  let runsTouched = false;

  // ---- top fields
  const errorSummary = h("div.error-box#form-errors", { role: "alert", tabindex: "-1", hidden: true });
  const protocolSelect = h("select#protocol", { "aria-describedby": "protocol-help" },
    data.protocols.map((p) => h("option", { value: p.name, text: p.name })));
  const protocolHelp = h("p.hint#protocol-help");
  const runsInput = h("input#runs", { type: "number", inputmode: "numeric", min: specSchema.properties.runs.minimum,
    max: specSchema.properties.runs.maximum, step: 1, "aria-describedby": "runs-help err-runs", dataset: { path: "runs" } });
  const seedInput = h("input#seed", { type: "number", inputmode: "numeric", min: 0, step: 1, value: 0,
    "aria-describedby": "seed-help err-seed", dataset: { path: "seed" } });
  const nameInput = h("input#name", { type: "text", maxlength: 200, autocomplete: "off", placeholder: "optional",
    "aria-describedby": "err-name", dataset: { path: "name" } });
  const plannedText = h("p.hint#runs-help", { "aria-live": "polite" });
  const extraInput = h("textarea#extra-set", { rows: 3, spellcheck: "false", placeholder: '{"robot.link_lengths": [100, 60, 40]}',
    "aria-describedby": "extra-help err-extra", dataset: { path: "__extra" } });
  const sweep = sweepEditor({ onChange: () => update() });
  const keyHints = new Map(); // field path -> its range ("≥ 2, ≤ 8, integer"), for the sweep's rows
  const preview = h("pre.spec-preview#spec-preview", { "aria-label": "The spec that will be submitted" });
  const groupsEl = h("div.groups");
  const fileInput = h("input#spec-file", { type: "file", accept: ".json,application/json", class: "visually-hidden",
    "aria-label": "Load a spec from a JSON file" });
  const submitButton = h("button.primary#submit", { type: "submit", text: "Submit experiment" });
  const estimate = estimator(submitButton);

  const topErrors = {};
  function errorSlot(key) {
    const el = h("p.field-error", { id: `err-${key}`, hidden: true });
    topErrors[key] = el;
    return el;
  }

  const form = h("form#new-form", { novalidate: true, "aria-labelledby": "new-title" },
    errorSummary,
    h("div.form-top", null,
      h("div.field", null, h("label", { for: "protocol", text: "Protocol" }), protocolSelect, protocolHelp, errorSlot("protocol")),
      h("div.field", null, h("label", { for: "runs", text: "Runs" }), runsInput, plannedText, errorSlot("runs")),
      h("div.field", null, h("label", { for: "seed", text: "Seed" }), seedInput,
        h("p.hint#seed-help", { text: "Results are reproducible from the spec and the seed." }), errorSlot("seed")),
      h("div.field", null, h("label", { for: "name", text: "Name" }), nameInput, errorSlot("name"))),
    h("h2", { text: "Parameters" }),
    h("p.hint", null, "Defaults are the protocol's (the source's values). A changed field becomes a ",
      h("code", { text: "set" }), " override of that path; fields the protocol varies per cell offer its values."),
    groupsEl,
    sweep.el,
    h("details.advanced", null,
      h("summary", { text: "More overrides (JSON)" }),
      h("div.field", null, h("label", { for: "extra-set", text: "More set overrides" }), extraInput,
        h("p.hint#extra-help", { text: "field path → value, e.g. {\"robot.link_lengths\": [100, 60, 40]}; wins over the form." }),
        errorSlot("extra"))),
    estimate.el,
    h("div.form-actions", null,
      submitButton,
      h("button", { type: "button", text: "Save spec…", on: { click: saveSpec } }),
      h("button", { type: "button", text: "Load spec…", on: { click: () => fileInput.click() } }), fileInput,
      h("button", { type: "button", text: "Reset to defaults", on: { click: () => {
        sweep.set({});
        build(protocol.name);
      } } })),
    h("h2", { text: "Spec" }), preview);

  clear(root).append(h("div.page-head", null, h("h1#new-title", { text: "New experiment" })), form);

  // ---- build the parameter form for a protocol
  function build(name, keep = {}) {
    protocol = byName[name] || data.protocols[0];
    protocolSelect.value = protocol.name;
    protocolHelp.textContent = protocol.description + (protocol.deterministic ? " Deterministic: one run is enough." : "");
    if (!runsTouched) runsInput.value = protocol.deterministic ? 1 : specSchema.properties.runs.default ?? 30;
    fields = [];
    groups = {};
    clear(groupsEl);
    const axes = new Set(protocol.axes);
    const touched = new Set([...Object.keys(protocol.defaults), ...protocol.axes].map((p) => p.split(".")[0]));
    const unread = [];
    // the known groups in their order, then any other group of the config schema (a group added later is shown)
    const order = [...GROUP_ORDER, ...Object.keys(schema.properties).filter((g) => !GROUP_ORDER.includes(g))];
    for (const group of order) {
      const gnode = resolve(schema.properties[group]);
      if (!gnode.properties) continue;
      if (ignored(group)) { // no run of this protocol reads the group: not shown (its values stay the defaults)
        unread.push(group);
        continue;
      }
      const list = h("div.group-fields");
      const count = h("span.changed-count");
      const gerr = h("p.field-error", { id: `err-group-${group}`, hidden: true });
      const details = h("details.group", { open: touched.has(group), dataset: { path: group } },
        h("summary", null, h("span", { text: GROUP_TITLES[group] || group }), " ", h("code.muted", { text: group }), count),
        gerr, list);
      groups[group] = { el: details, count, errorEl: gerr };
      addFields(list, gnode, group, protocol.config[group], axes);
      groupsEl.append(details);
    }
    if (unread.length) {
      groupsEl.append(h("p.hint#unread-groups", { text: `Not shown: ${unread.join(", ")}, which ${protocol.name} never reads.` }));
    }
    // groups nobody asked for stay folded; the form remembers values the user had typed (where still read)
    for (const [path, value] of Object.entries(keep)) if (!ignored(path)) setField(path, value);
    sweep.setKeys(fields.map((f) => f.path), (path) => keyHints.get(path) || "");
    update();
  }

  /** The plant as its transfer function, "H(s) = 4/(s² + 12s + 4)", kept up to date as its fields change. */
  function plantLine(fieldset) {
    const line = h("p.hint.plant-text", { "aria-live": "polite" });
    const read = (k) => fieldset.querySelector(`[data-path="robot.plant.${k}"] input`)?.value;
    const show = () => {
      const [num, a1, a0] = ["num", "a1", "a0"].map(read);
      line.textContent = `H(s) = ${num}/(s² + ${a1}s + ${a0})`;
    };
    fieldset.addEventListener("input", show);
    fieldset.append(line);
    show();
  }

  /** Whether the protocol reads no part of `path` (GET /protocols/{name}'s ignores: keys or whole groups). */
  function ignored(path) {
    return (protocol.ignores || []).some((p) => path === p || path.startsWith(`${p}.`));
  }

  function addFields(container, node, prefix, base, axes) {
    for (const [key, sub] of Object.entries(node.properties)) {
      const path = `${prefix}.${key}`;
      if (ignored(path)) continue;
      const { node: inner } = unwrap(resolve, sub);
      const kind = kindOf(resolve, inner);
      if (kind === "object" && !axes.has(path)) {
        const nested = h("fieldset.nested", { dataset: { path } }, h("legend", null, inner.title || key, " ",
          h("code.muted", { text: path })));
        if (inner.description || sub.description) nested.append(h("p.hint", { text: sub.description || inner.description }));
        addFields(nested, inner, path, base?.[key], axes);
        if (path === "robot.plant") plantLine(nested);
        container.append(nested);
        continue;
      }
      container.append(field(path, sub, base?.[key], axes.has(path)));
    }
  }

  function field(path, sub, base, isAxis) {
    const ed = editor(resolve, path, sub, base, update);
    const { node } = unwrap(resolve, sub);
    const title = sub.title || node.title || path.split(".").pop();
    const hintId = `hint-${ed.el.id || uniqueId("h")}`;
    const errId = `err-${ed.el.id || uniqueId("x")}`;
    const errorEl = h("p.field-error", { id: errId, hidden: true });
    const range = rangeText(node);
    keyHints.set(path, range);
    const description = sub.description || node.description;
    const hint = h("p.hint", { id: hintId }, [description, range].filter(Boolean).join(" · "));
    const labelFor = ed.input?.id || ed.el.id;
    const wrap = h("div.field", { dataset: { path } },
      h("label", { for: labelFor }, title, " ", h("code.muted", { text: path })));
    const entry = { path, base, el: ed.el, input: ed.input, wrap, errorEl, get: ed.get, set: ed.set };
    if (isAxis) {
      const values = [];
      for (const cell of protocol.cells) {
        if (path in cell && !values.some((v) => sameValue(v, cell[path]))) values.push(cell[path]);
      }
      const selectId = uniqueId("axis");
      const select = h("select", { id: selectId, dataset: { path }, "aria-describedby": `${hintId} ${errId}` },
        h("option", { value: ALL_CELLS, text: `every cell (${values.map(short).join(" / ")})` }),
        values.map((v, i) => h("option", { value: String(i), text: short(v) })),
        h("option", { value: OTHER, text: "another value…" }));
      const editorWrap = h("div.axis-editor", { hidden: true }, ed.el);
      select.addEventListener("change", () => {
        editorWrap.hidden = select.value !== OTHER;
        update();
      });
      wrap.querySelector("label").htmlFor = selectId;
      if (ed.input) ed.input.setAttribute("aria-label", `${title}: another value`);
      wrap.append(select, editorWrap, hint, errorEl);
      hint.append(h("span.axis-note", { text: " · varies by cell: pick one to run only those cells" }));
      Object.assign(entry, {
        axis: true, select, input: select,
        value: () => {
          if (select.value === ALL_CELLS) return undefined;
          if (select.value === OTHER) return ed.get();
          return values[Number(select.value)];
        },
        set: (v) => {
          const i = values.findIndex((x) => sameValue(x, v));
          if (v === undefined) select.value = ALL_CELLS;
          else if (i >= 0) select.value = String(i);
          else {
            select.value = OTHER;
            ed.set(v);
          }
          editorWrap.hidden = select.value !== OTHER;
        },
      });
    } else {
      if (ed.input) ed.input.setAttribute("aria-describedby", `${hintId} ${errId}`);
      wrap.append(ed.el, hint, errorEl);
      entry.value = () => {
        const v = ed.get();
        return sameValue(v, base) ? undefined : v;
      };
    }
    fields.push(entry);
    return wrap;
  }

  function setField(path, value) {
    const f = fields.find((x) => x.path === path);
    if (f) {
      f.set(value);
      return true;
    }
    if (value && typeof value === "object" && !Array.isArray(value) && fields.some((x) => x.path.startsWith(`${path}.`))) {
      return Object.entries(value).every(([k, v]) => setField(`${path}.${k}`, v));
    }
    return false;
  }

  // ---- the spec
  function parseJsonObject(text) {
    const t = text.trim();
    if (!t) return {};
    try {
      return JSON.parse(t);
    } catch {
      return t;
    }
  }

  function currentSpec() {
    const set = {};
    for (const f of fields) {
      const v = f.value();
      if (v !== undefined) set[f.path] = v;
    }
    const extra = parseJsonObject(extraInput.value);
    if (extra && typeof extra === "object" && !Array.isArray(extra)) Object.assign(set, extra);
    const swept = sweep.get();
    const spec = { protocol: protocol.name, runs: parseNumber(runsInput.value), seed: parseNumber(seedInput.value), set };
    if (typeof extra === "string") spec.set = extra; // not JSON: the API names it
    if (Object.keys(swept).length) spec.sweep = swept;
    if (nameInput.value.trim()) spec.name = nameInput.value.trim();
    return spec;
  }

  function plannedCells(spec) {
    if (spec.sweep && typeof spec.sweep === "object") {
      return Object.values(spec.sweep).reduce((n, v) => n * (Array.isArray(v) ? v.length : 1), 1);
    }
    let cells = protocol.cells.map((c) => ({ ...c }));
    for (const [path, value] of Object.entries(spec.set || {})) {
      if (!protocol.axes.includes(path)) continue;
      const matching = cells.filter((c) => sameValue(c[path], value));
      if (matching.length) cells = matching;
      else {
        const seen = [];
        for (const c of cells) {
          const next = { ...c, [path]: value };
          if (!seen.some((s) => sameValue(s, next))) seen.push(next);
        }
        cells = seen;
      }
    }
    return cells.length;
  }

  function update() {
    const spec = currentSpec();
    preview.textContent = JSON.stringify(spec, null, 2);
    estimate.schedule(spec);
    const cells = plannedCells(spec);
    const runs = Number(spec.runs);
    plannedText.textContent = Number.isInteger(runs) && runs > 0
      ? `${cells} cell${cells === 1 ? "" : "s"} × ${runs} run${runs === 1 ? "" : "s"} = ${cells * runs} run${cells * runs === 1 ? "" : "s"}`
      : "";
    for (const [group, g] of Object.entries(groups)) {
      const changed = Object.keys(spec.set || {}).filter((p) => p.split(".")[0] === group).length;
      g.count.textContent = changed ? ` · ${changed} changed` : "";
    }
  }

  // ---- errors at the fields
  function clearErrors() {
    errorSummary.hidden = true;
    clear(errorSummary);
    for (const el of root.querySelectorAll(".field-error")) {
      el.hidden = true;
      el.textContent = "";
    }
    for (const el of root.querySelectorAll("[aria-invalid]")) el.removeAttribute("aria-invalid");
  }

  function locate(fieldPath, msg) {
    // -> {errorEl, input}
    const top = { runs: runsInput, seed: seedInput, name: nameInput, protocol: protocolSelect };
    const head = fieldPath.split(".")[0];
    if (head in top) return { errorEl: topErrors[head], input: top[head] };
    if (head === "sweep") return sweep.locate(fieldPath, msg);
    if (head === "set") {
      const path = fieldPath.split(".").slice(1);
      const extra = parseJsonObject(extraInput.value);
      for (let n = path.length; n >= 1; n--) {
        const p = path.slice(0, n).join(".");
        if (extra && typeof extra === "object" && p in extra) return { errorEl: topErrors.extra, input: extraInput };
        const f = fields.find((x) => x.path === p);
        if (f) {
          const details = f.wrap.closest("details");
          if (details) details.open = true;
          return { errorEl: f.errorEl, input: f.input };
        }
        if (n === 1 && groups[p]) {
          groups[p].el.open = true;
          return { errorEl: groups[p].errorEl, input: groups[p].el.querySelector("input, select, textarea") };
        }
      }
      return { errorEl: topErrors.extra, input: extraInput };
    }
    return { errorEl: null, input: null };
  }

  function showErrors(exc) {
    clearErrors();
    const problems = exc.problems.length ? exc.problems : [{ field: "", msg: exc.message }];
    const items = [];
    let firstInput = null;
    for (const raw of problems) {
      const p = { ...raw, msg: String(raw.msg || "") };
      if (p.field && p.msg.startsWith(`${p.field}: `)) p.msg = p.msg.slice(p.field.length + 2);
      const inner = p.field?.startsWith("set.") ? p.field.slice(4) : null;
      if (inner && p.msg.startsWith(`${inner}: `)) p.msg = p.msg.slice(inner.length + 2);
      const { errorEl, input } = locate(p.field || "", p.msg);
      if (errorEl) {
        errorEl.hidden = false;
        errorEl.textContent = errorEl.textContent ? `${errorEl.textContent}; ${p.msg}` : p.msg;
      }
      if (input) {
        input.setAttribute("aria-invalid", "true");
        firstInput = firstInput || input;
      }
      const link = h("button.link", { type: "button", text: p.field ? `${p.field}: ${p.msg}` : p.msg,
        on: { click: () => input?.focus() } });
      items.push(h("li", null, link));
    }
    errorSummary.append(h("strong", { text: exc.status === 422 ? "The spec was not accepted:" : "Submission failed:" }),
      h("ul", null, items));
    errorSummary.hidden = false;
    errorSummary.focus();
  }

  // ---- actions
  let idempotencyKey = null;
  let lastSubmitted = null;
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const spec = currentSpec();
    const text = JSON.stringify(spec);
    if (text !== lastSubmitted) {
      idempotencyKey = crypto.randomUUID ? crypto.randomUUID() : `${Date.now()}-${Math.random()}`;
      lastSubmitted = text;
    }
    submitButton.disabled = true;
    submitButton.textContent = "Submitting…";
    try {
      const created = await api.submit(spec, idempotencyKey);
      clearErrors();
      flash(`Experiment ${created.id} submitted.`, "info");
      location.hash = `#/experiments/${encodeURIComponent(created.id)}`;
    } catch (exc) {
      showErrors(exc);
    } finally {
      submitButton.disabled = false;
      submitButton.textContent = "Submit experiment";
      estimate.apply(); // still over a limit: stays disabled
    }
  });

  function saveSpec() {
    const spec = currentSpec();
    saveFile(`${spec.name || spec.protocol}-spec.json`, `${JSON.stringify(spec, null, 2)}\n`);
  }

  function load(spec) {
    if (!spec || typeof spec !== "object" || !byName[spec.protocol]) {
      throw new Error(`not a spec of a known protocol (protocol: ${JSON.stringify(spec?.protocol)})`);
    }
    clearErrors();
    runsTouched = spec.runs !== undefined;
    if (spec.runs !== undefined) runsInput.value = spec.runs;
    seedInput.value = spec.seed ?? 0;
    nameInput.value = spec.name ?? "";
    build(spec.protocol);
    const extra = {};
    for (const [path, value] of Object.entries(spec.set || {})) if (!setField(path, value)) extra[path] = value;
    extraInput.value = Object.keys(extra).length ? JSON.stringify(extra, null, 1) : "";
    sweep.set(spec.sweep);
    if (extraInput.value) form.querySelector("details.advanced").open = true;
    update();
  }

  fileInput.addEventListener("change", async () => {
    const file = fileInput.files[0];
    if (!file) return;
    try {
      load(JSON.parse(await file.text()));
      flash(`Loaded ${file.name}.`, "info");
    } catch (exc) {
      flash(`Could not load ${file.name}: ${exc.message}`);
    }
    fileInput.value = "";
  });
  protocolSelect.addEventListener("change", () => build(protocolSelect.value));
  runsInput.addEventListener("input", () => {
    runsTouched = true;
    update();
  });
  for (const el of [seedInput, nameInput, extraInput]) el.addEventListener("input", update);

  // ---- start: a clone of an experiment's spec, a protocol by name, or the first protocol
  const from = query.get("from");
  build(query.get("protocol") || "step-response");
  if (from) {
    try {
      const exp = await api.experiment(from);
      load(exp.spec);
      nameInput.value = exp.spec.name ? `${exp.spec.name} (copy)` : "";
      update();
    } catch (exc) {
      flash(`Could not load experiment ${from}: ${exc.message}`);
    }
  }
  return () => estimate.stop();
}

export { kindOf, resolver, unwrap };
