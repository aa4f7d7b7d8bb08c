// The new-experiment form's sweep: one row per swept key (a RunConfig path, offered from the fields the
// protocol reads) with its values as a list ("6, 12, 24"; JSON for lists or strings with commas: "[6, 6], [12, 12]"),
// rows added and removed. The API's 422 for a sweep names the key ("sweep.haea.population"): locate() maps it
// to that row's values (or its key, for an unknown key), so the message shows at its own field.
//
// sweepEditor({onChange}) -> {el, get(), set(sweep), setKeys(paths, describe), locate(field, msg), focus()}

import { h, uniqueId } from "../dom.js";

/** A values text as a list: JSON if it reads as one (`6, 12` or `[6, 6], [12, 12]` or `"a", "b"`), else
 * comma-separated words, numbers where they are numbers ("torch-batch, numpy"). */
export function parseValues(text) {
  const t = text.trim();
  if (!t) return [];
  try {
    const list = JSON.parse(`[${t}]`);
    if (Array.isArray(list)) return list;
  } catch {
    // not JSON: words
  }
  return t.split(",").map((w) => w.trim()).filter(Boolean).map((w) => {
    const n = Number(w);
    return Number.isFinite(n) ? n : w;
  });
}

/** The values of a sweep as the row shows them: numbers and words bare, anything else as JSON. */
export function valuesText(values) {
  return (Array.isArray(values) ? values : [values]).map((v) =>
    (typeof v === "string" && v.trim() === v && v && !/[,"[\]{}]/.test(v) && !Number.isFinite(Number(v)) ? v : JSON.stringify(v)))
    .join(", ");
}

export function sweepEditor({ onChange = () => {} } = {}) {
  const rows = []; // {el, keyInput, valuesInput, hint, errorEl}
  let describe = () => "";
  const listId = uniqueId("sweep-keys");
  const datalist = h("datalist", { id: listId });
  const rowsEl = h("div.sweep-rows");
  const empty = h("p.hint#sweep-empty", { text: "No sweep: the protocol's own cells run." });
  const addButton = h("button#sweep-add", { type: "button", text: "Add a swept key", on: { click: () => {
    addRow("", []).keyInput.focus();
    changed();
  } } });
  const errorEl = h("p.field-error#err-sweep", { hidden: true });
  const el = h("fieldset.sweep#sweep-editor", { "aria-describedby": "sweep-help err-sweep" },
    h("legend", { text: "Sweep" }),
    h("p.hint#sweep-help", { text: "Each swept key with a list of values: the grid of their values replaces the protocol's own cells." }),
    datalist, empty, rowsEl, addButton, errorEl);

  function changed(notify = true) {
    empty.hidden = rows.length > 0;
    rows.forEach((r, i) => {
      const key = r.keyInput.value.trim();
      r.el.dataset.key = key;
      r.removeButton.setAttribute("aria-label", `Remove the swept key ${key || i + 1}`);
      const n = parseValues(r.valuesInput.value).length;
      r.hint.textContent = [describe(key), key ? `${n} value${n === 1 ? "" : "s"}` : "a field path, e.g. haea.population"]
        .filter(Boolean).join(" · ");
    });
    if (notify) onChange();
  }

  function addRow(key, values) {
    const id = uniqueId("sweep");
    const keyInput = h("input.sweep-key", { id: `${id}-key`, type: "text", list: listId, autocomplete: "off", spellcheck: "false",
      placeholder: "haea.population", value: key, "aria-describedby": `${id}-hint ${id}-err` });
    const valuesInput = h("input.sweep-values", { id: `${id}-values`, type: "text", autocomplete: "off", spellcheck: "false",
      placeholder: "6, 12, 24", value: valuesText(values), "aria-describedby": `${id}-hint ${id}-err` });
    const hint = h("p.hint", { id: `${id}-hint` });
    const rowError = h("p.field-error", { id: `${id}-err`, hidden: true });
    const row = { keyInput, valuesInput, hint, errorEl: rowError };
    row.removeButton = h("button.small", { type: "button", text: "Remove", on: { click: () => {
      rows.splice(rows.indexOf(row), 1);
      row.el.remove();
      changed();
    } } });
    row.el = h("div.sweep-row", null,
      h("span.subfield", null, h("label", { for: keyInput.id, text: "Key" }), keyInput),
      h("span.subfield.sweep-values-field", null, h("label", { for: valuesInput.id, text: "Values" }), valuesInput),
      row.removeButton, hint, rowError);
    for (const input of [keyInput, valuesInput]) input.addEventListener("input", changed);
    rows.push(row);
    rowsEl.append(row.el);
    return row;
  }

  /** The sweep: {key: [values]} of the rows with a key (a key twice: the later row). */
  function get() {
    const sweep = {};
    for (const r of rows) {
      const key = r.keyInput.value.trim();
      if (key) sweep[key] = parseValues(r.valuesInput.value);
    }
    return sweep;
  }

  function set(sweep) {
    rows.splice(0).forEach((r) => r.el.remove());
    for (const [key, values] of Object.entries(sweep || {})) addRow(key, values);
    changed();
  }

  /** The key paths offered, and what a key is ("≥ 2, integer"). */
  function setKeys(paths, describeKey) {
    describe = describeKey || (() => "");
    datalist.replaceChildren(...paths.map((p) => h("option", { value: p })));
    changed(false);
  }

  /** Where the API's problem at `field` ("sweep", "sweep.KEY[.…]") shows: {errorEl, input}. */
  function locate(field, msg = "") {
    const inner = field.startsWith("sweep.") ? field.slice(6) : null;
    const named = inner ?? /sweep\['([^']+)'\]/.exec(msg)?.[1];
    const row = named && [...rows].reverse().find((r) => {
      const key = r.keyInput.value.trim();
      return key && (named === key || named.startsWith(`${key}.`));
    });
    if (!row) return { errorEl, input: rows[0]?.keyInput || addButton };
    return { errorEl: row.errorEl, input: /unknown field/.test(msg) ? row.keyInput : row.valuesInput };
  }

  changed(false);
  return { el, get, set, setKeys, locate };
}
