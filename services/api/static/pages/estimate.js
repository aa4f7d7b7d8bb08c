// The new-experiment form's live estimate: POST /experiments/estimate (a dry run, nothing stored) as the
// form changes, debounced; shows the cells, the runs and the worst-case CPU time, and when the spec is
// over one of the service's limits lists why and keeps Submit disabled. A spec the API refuses (422)
// is left to Submit, which shows the problems at their fields.

import { api } from "../api.js";
import { clear, h, num } from "../dom.js";

const DEBOUNCE_MS = 350;
const COUNT = new Intl.NumberFormat("en");

/** CPU seconds in words: "0.4 s", "3 min 20 s", "5.2 h", "3.1 days", "2.4 years". */
export function cpuTime(seconds) {
  if (seconds === null || seconds === undefined || !Number.isFinite(seconds)) return "unknown";
  if (seconds < 1) return seconds < 0.05 ? "under 0.1 s" : `${seconds.toFixed(1)} s`;
  if (seconds < 60) return `${Math.round(seconds)} s`;
  if (seconds < 3600) return `${Math.floor(seconds / 60)} min ${Math.round(seconds % 60)} s`;
  if (seconds < 2 * 86400) return `${num(seconds / 3600, 2)} h`;
  if (seconds < 2 * 365 * 86400) return `${num(seconds / 86400, 2)} days`;
  return `${num(seconds / (365 * 86400), 2)} years`;
}

function where(problem) {
  const loc = Array.isArray(problem.loc) ? problem.loc.filter((p) => p !== "body") : [];
  return loc.length ? loc.join(".") : "";
}

/** estimator(submitButton) -> {el, schedule(spec), apply()}: apply() sets Submit's state again (after a submit). */
export function estimator(submitButton) {
  const summary = h("p#estimate-summary", { text: "Estimating…" });
  const problems = h("div.error-box#estimate-problems", { role: "alert", hidden: true });
  const el = h("section.estimate#estimate", { "aria-labelledby": "estimate-title", "aria-live": "polite" },
    h("h2#estimate-title", { text: "Estimate" }), summary, problems,
    h("p.hint", { text: "The worst case (no early stop, every network trained to its iteration limit) at the speeds measured on the project's 2-core machine (motionlearn.study.estimate)." }));
  let timer = null;
  let ctrl = null;
  let blocked = false;
  let lastText = null;

  function apply() {
    if (blocked) submitButton.disabled = true;
    submitButton.title = blocked ? "The spec is over the service's limits: see the estimate" : "";
    submitButton.setAttribute("aria-describedby", "estimate-summary");
  }

  function show(est) {
    const cells = est.cells.length;
    clear(summary).append(
      h("strong", { text: `${cells} cell${cells === 1 ? "" : "s"} · ${est.runs} run${est.runs === 1 ? "" : "s"}` }),
      ` · worst-case CPU time ${cpuTime(est.cpu_seconds)}`,
      h("span.muted", { text: ` (longest run ${cpuTime(est.run_seconds_max)}; ${COUNT.format(est.evaluations)} fitness evaluations` +
        (est.pattern_updates_worst ? `, ${COUNT.format(est.pattern_updates_worst)} pattern updates` : "") + ")" }));
    summary.dataset.runs = String(est.runs);
    blocked = !est.within_limits;
    clear(problems);
    problems.hidden = !blocked;
    if (blocked) {
      problems.append(h("strong", { text: "Over the service's limits, Submit is disabled:" }),
        h("ul", null, (est.problems || []).map((p) => h("li", null,
          where(p) ? h("code", { text: where(p) }) : null, where(p) ? ": " : "", p.msg))));
    }
    submitButton.disabled = blocked;
    apply();
  }

  async function run(spec) {
    if (ctrl) ctrl.abort();
    const mine = new AbortController();
    ctrl = mine;
    try {
      const est = await api.estimate(spec, mine.signal);
      if (mine.signal.aborted) return;
      show(est);
    } catch (exc) {
      if (exc.name === "AbortError" || mine.signal.aborted) return;
      blocked = false;
      submitButton.disabled = false;
      problems.hidden = true;
      delete summary.dataset.runs;
      summary.textContent = exc.status === 422
        ? `No estimate: the spec is not valid yet (${exc.message}).`
        : `No estimate: ${exc.message}`;
      apply();
    } finally {
      if (ctrl === mine) ctrl = null;
    }
  }

  return {
    el,
    apply,
    schedule(spec) {
      const text = JSON.stringify(spec);
      if (text === lastText) return;
      lastText = text;
      clearTimeout(timer);
      summary.classList.add("stale");
      timer = setTimeout(() => {
        summary.classList.remove("stale");
        run(spec);
      }, DEBOUNCE_MS);
    },
    stop() {
      clearTimeout(timer);
      if (ctrl) ctrl.abort();
    },
  };
}
