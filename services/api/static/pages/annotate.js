// The experiment page's description: its name, tags and notes, edited and saved with PATCH
// /experiments/{id} (only the fields that changed are sent). The API's 422 is shown at the field it
// names (tags.N: that tag). A new state of the experiment (the long-poll) refills the fields that the
// user has not touched since the last save.

import { api } from "../api.js";
import { flash, h } from "../dom.js";

const TAG_SPLIT = /[\s,]+/; // a tag has neither spaces nor commas (^[A-Za-z0-9_.:/+-]{1,40}$)

export function parseTags(text) {
  return text.split(TAG_SPLIT).filter(Boolean);
}

/** annotate(exp, onSaved(exp)) -> {el, show(exp)}. */
export function annotate(initial, onSaved = () => {}) {
  let exp = initial;
  const nameInput = h("input#edit-name", { type: "text", maxlength: 200, autocomplete: "off", placeholder: "no name",
    "aria-describedby": "err-edit-name" });
  const tagsInput = h("input#edit-tags", { type: "text", autocomplete: "off", spellcheck: "false",
    placeholder: "e.g. baseline week-51", "aria-describedby": "edit-tags-help err-edit-tags" });
  const notesInput = h("textarea#edit-notes", { rows: 4, maxlength: 5000, placeholder: "what this experiment is for, what it showed…",
    "aria-describedby": "err-edit-notes" });
  const errors = {
    name: h("p.field-error#err-edit-name", { hidden: true }),
    tags: h("p.field-error#err-edit-tags", { hidden: true }),
    notes: h("p.field-error#err-edit-notes", { hidden: true }),
  };
  const inputs = { name: nameInput, tags: tagsInput, notes: notesInput };
  const saveButton = h("button.primary#save-annotations", { type: "submit", text: "Save" });
  const resetButton = h("button#reset-annotations", { type: "button", text: "Undo changes" });
  const statusText = h("span.muted#annotate-status", { role: "status", "aria-live": "polite" });
  const otherError = h("div.error-box#annotate-error", { role: "alert", hidden: true });
  const form = h("form.annotate#annotate-form", { novalidate: true },
    h("div.annotate-grid", null,
      h("div.field", null, h("label", { for: "edit-name", text: "Name" }), nameInput, errors.name),
      h("div.field", null, h("label", { for: "edit-tags", text: "Tags" }), tagsInput,
        h("p.hint#edit-tags-help", { text: "Separated by spaces or commas; letters, digits and _ . : / + - (at most 40 characters, 20 tags)." }),
        errors.tags),
      h("div.field.wide", null, h("label", { for: "edit-notes", text: "Notes" }), notesInput, errors.notes)),
    otherError,
    h("div.form-actions", null, saveButton, resetButton, statusText));
  const el = h("details.annotate-box#annotate", null, h("summary", { text: "Edit name, tags and notes" }), form);

  const current = () => ({ name: nameInput.value.trim() || null, tags: parseTags(tagsInput.value),
    notes: notesInput.value.trim() ? notesInput.value : null });
  const stored = () => ({ name: exp.name ?? null, tags: exp.tags || [], notes: exp.notes ?? null });
  function changes() {
    const now = current();
    const was = stored();
    const out = {};
    for (const key of Object.keys(now)) if (JSON.stringify(now[key]) !== JSON.stringify(was[key])) out[key] = now[key];
    return out;
  }
  function dirty() {
    return Object.keys(changes()).length > 0;
  }
  function renderState() {
    const n = Object.keys(changes()).length;
    saveButton.disabled = n === 0;
    resetButton.disabled = n === 0;
    if (n) statusText.textContent = `${n} field${n === 1 ? "" : "s"} changed, not saved`;
    else if (statusText.textContent.endsWith("not saved")) statusText.textContent = "";
  }
  function clearErrors() {
    otherError.hidden = true;
    for (const [key, e] of Object.entries(errors)) {
      e.hidden = true;
      e.textContent = "";
      inputs[key].removeAttribute("aria-invalid");
    }
  }
  function fill() {
    const was = stored();
    nameInput.value = was.name ?? "";
    tagsInput.value = was.tags.join(" ");
    notesInput.value = was.notes ?? "";
    renderState();
  }

  function showErrors(exc, sent) {
    clearErrors();
    const problems = exc.problems;
    if (!problems.length) {
      otherError.textContent = `Not saved: ${exc.message}`;
      otherError.hidden = false;
      return;
    }
    let first = null;
    for (const p of problems) {
      const [head, index] = String(p.field || "").split(".");
      const msg = String(p.msg || "").replace(/^Value error, /, "");
      if (errors[head]) {
        const tag = head === "tags" && index !== undefined ? sent.tags?.[Number(index)] : undefined;
        const text = tag !== undefined ? `tag “${tag}”: ${msg}` : msg;
        errors[head].textContent = errors[head].textContent ? `${errors[head].textContent}; ${text}` : text;
        errors[head].hidden = false;
        inputs[head].setAttribute("aria-invalid", "true");
        first = first || inputs[head];
      } else {
        otherError.hidden = false;
        otherError.textContent = `${otherError.textContent} ${p.field ? `${p.field}: ` : ""}${msg}`.trim();
      }
    }
    first?.focus();
  }

  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const sent = changes();
    if (!Object.keys(sent).length) return;
    saveButton.disabled = true;
    statusText.textContent = "Saving…";
    try {
      exp = await api.update(exp.id, sent);
      clearErrors();
      fill();
      statusText.textContent = "Saved.";
      flash("Saved.", "info");
      onSaved(exp);
    } catch (exc) {
      statusText.textContent = "Not saved.";
      showErrors(exc, sent);
      renderState();
    }
  });
  resetButton.addEventListener("click", () => {
    clearErrors();
    statusText.textContent = "";
    fill();
  });
  for (const input of Object.values(inputs)) input.addEventListener("input", renderState);
  fill();

  return {
    el,
    /** A newer state of the experiment: fields with unsaved edits keep them. */
    show(next) {
      const edited = dirty();
      exp = next;
      if (!edited) fill();
      else renderState();
    },
  };
}
