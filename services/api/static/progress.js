// An experiment's progress in words and as a bar, shared by the list and the experiment page.
// The bar is the work done (progress.work_fraction: runs weighted by their cell's cost, running runs by
// their share of work done), not runs_done / runs_total: a cancelled run counts as "done" there, so a cancelled experiment
// would show a full bar. A cancelled experiment's bar is the runs that really finished.

import { duration, when } from "./dom.js";

/** "in runs: 6/80 targets" from the running runs' progress ({done,total,...} or {targets_done, targets_total}). */
export function runningText(running) {
  if (!running || typeof running !== "object") return "";
  const done = running.targets_done ?? running.done;
  const total = running.targets_total ?? running.total;
  if (Number.isFinite(done) && Number.isFinite(total) && total > 0) return `in runs: ${done}/${total} targets`;
  return "";
}

/** "ETA 17:42:10 (in 3 min 12 s)", or "" without an estimate. */
export function etaText(eta, now = Date.now()) {
  if (!eta) return "";
  const t = new Date(eta).getTime();
  if (!Number.isFinite(t)) return "";
  const left = (t - now) / 1000;
  return `ETA ${when(eta)}${left > 1 ? ` (in ${duration(left)})` : " (any moment)"}`;
}

/**
 * {percent, parts, label}: the bar's value (0..100), the words ("3/8 runs", "2 running", "ETA …"), and an
 * accessible label for the bar. `long`: the experiment page's fuller wording.
 */
export function progressInfo(exp, { long = false } = {}) {
  const p = exp.progress || {};
  const total = p.runs_total || 0;
  const parts = [];
  let percent;
  if (exp.status === "cancelled") {
    const finished = (p.runs_succeeded || 0) + (p.runs_failed || 0);
    percent = total ? Math.round((100 * finished) / total) : 0;
    parts.push(`${p.runs_succeeded || 0} succeeded`);
    if (p.runs_failed) parts.push(`${p.runs_failed} failed`);
    parts.push(`${p.runs_cancelled || 0} cancelled`);
    return { percent, parts, label: `${exp.id}: cancelled, ${finished} of ${total} runs finished` };
  }
  const work = Number.isFinite(p.work_fraction) ? p.work_fraction : p.fraction || 0;
  percent = Math.round(100 * Math.min(1, Math.max(0, work)));
  parts.push(long ? `${p.runs_done}/${total} runs done` : `${p.runs_done}/${total} runs`);
  if (long) parts.push(`${p.runs_succeeded} succeeded`);
  if (p.runs_failed) parts.push(`${p.runs_failed} failed`);
  if (p.runs_running) parts.push(`${p.runs_running} running`);
  if (long && p.runs_queued) parts.push(`${p.runs_queued} queued`);
  const inner = runningText(p.running);
  if (inner) parts.push(inner);
  const eta = etaText(p.eta);
  if (eta) parts.push(eta);
  return { percent, parts, label: `${exp.id}: ${percent}% of the work done` };
}
