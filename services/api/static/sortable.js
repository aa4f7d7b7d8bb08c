// Client-side sorting of a table's rows by a column: a button in each header (aria-sort on the <th>).
// The state object {index, dir} outlives the table, so a table drawn again (a refresh) keeps its order.
// A cell sorts by its data-sort attribute when it has one, else by its text; numbers as numbers
// ("1.5 ± 0.2" by 1.5), empty and "—" last.

const COLLATOR = new Intl.Collator(undefined, { numeric: true, sensitivity: "base" });

function key(cell) {
  const raw = cell?.dataset.sort ?? cell?.textContent ?? "";
  const text = String(raw).trim();
  if (text === "" || text === "—") return { empty: true };
  const n = Number.parseFloat(text);
  return Number.isFinite(n) && /^[-+−]?[\d.]/.test(text) ? { n } : { s: text };
}

function compare(a, b) {
  if (a.empty || b.empty) return (a.empty ? 1 : 0) - (b.empty ? 1 : 0);
  if ("n" in a && "n" in b) return a.n - b.n;
  if ("n" in a) return -1;
  if ("n" in b) return 1;
  return COLLATOR.compare(a.s, b.s); // "population=5" before "population=10"
}

/** Apply `state`'s order to the table's first tbody; headers with data-nosort get no button. */
export function sortable(table, state, onChange = () => {}) {
  const headers = [...table.tHead.rows[0].cells];
  const tbody = table.tBodies[0];
  const original = [...tbody.rows];
  function apply() {
    headers.forEach((th, i) => {
      if (i === state.index) th.setAttribute("aria-sort", state.dir === "asc" ? "ascending" : "descending");
      else if (!("nosort" in th.dataset)) th.setAttribute("aria-sort", "none");
      const b = th.querySelector("button.sort");
      if (b) b.dataset.dir = i === state.index ? state.dir : "";
    });
    let rows = original;
    if (state.index !== null && state.index !== undefined) {
      const sign = state.dir === "asc" ? 1 : -1;
      rows = original.map((tr, i) => ({ tr, i, k: key(tr.cells[state.index]) }))
        .sort((a, b) => {
          const c = compare(a.k, b.k);
          return (a.k.empty || b.k.empty ? c : sign * c) || a.i - b.i;
        })
        .map((x) => x.tr);
    }
    tbody.append(...rows);
  }
  headers.forEach((th, i) => {
    if ("nosort" in th.dataset || th.querySelector("button.sort")) return;
    const label = th.textContent;
    const button = document.createElement("button");
    button.type = "button";
    button.className = "sort";
    button.textContent = label;
    button.title = th.title || `Sort by ${label}`;
    button.addEventListener("click", () => {
      state.dir = state.index === i && state.dir === "asc" ? "desc" : "asc";
      state.index = i;
      apply();
      onChange(state);
    });
    th.replaceChildren(button);
  });
  apply();
  return apply;
}
