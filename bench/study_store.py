"""A finished study's bound read from the service's store (issue 25 item 3, the service path).

Run: ``python -m bench.study_store DATA_DIR [--cpu-log FILE] [--cores N] [--ns HIDDEN@WIDTH=NS ...] [--repeats 3]
[--stopped FROM/TO ...] [--json PATH]``, alone, after the study (``motionlearn reproduce --data-dir DATA_DIR``).
Opening the store writes into DATA_DIR (SQLite's WAL files): run it on a copy of a committed study's data.

``bench.study_bound`` runs a study on the process pool and counts the pattern updates in its engines; a study
made through the embedded service (the committed faithful report) keeps no engine counters, so this reads
the same count from what the store keeps of every run: each trained target's record (``epochs`` per joint,
the set it trained on, a failed sample's ``retrain_epochs``; ``motionlearn.learning.progress.presentations``
counts exactly what the engine counts, ``epochs.sum() x patterns`` per call; tests/test_bench.py checks the
two against each other on real runs). Per protocol:

- **updates**: pattern updates (one joint's network shown one sample once) of the runs the lane engine trains;
  a run it does not train (an rbf network, fitted whole; ``torch-batch``, ``after-epoch`` or network-chained
  dependent inputs: ``engine_supports``) is counted as "not engine-trained" and left out of the bound;
- **bound** (the one every ratio uses): each run's updates x the lane kernel's ns per update with every lane
  busy, at the run's hidden sizes and its own call's input width (``call_width(joints, network)``: 2 for an
  independent network, joints + 1 for a dependent one, more with ``pose_inputs``: the narrowest width its
  calls run at), summed, over the cores. That is the ideal: an engine pads every job to its widest call, and
  the service's batches mix runs of every cell and protocol that share a network rule, so an independent run
  batched with dependent ones pays for the dependent runs' width; that padding is waste over the ideal and
  shows in wall / bound;
- **bound at the study's padded width**: the same updates at the widest call width of the study's runs with
  the same network rule (``network_widths``: what one engine serving all of them pads to, the most any of the
  study's batches padded them to). This was the only bound before (its whole-study wall / bound, 0.79-0.82
  on the faithful study, was no waste measure: it charged every independent run the dependent runs'
  padding); it is kept beside the ideal for comparison;
- **span**: the first run's start to the last run's end (protocols overlap: the service batches runs of
  several protocols that share a network rule in one task), and span / bound;
- **run time**: the runs' own wall seconds summed.

The ns per update is ``bench.study_bound.full_lane_ns`` measured in this process for each (hidden, width) pair
the two bounds need (unless ``--ns`` gives it: ``HIDDEN@WIDTH=NS``, e.g. ``8,8@4=170``; the older ``HIDDEN=NS``
means that hidden size at the study's padded width), at the reference rule (float64; a note is printed when
the study's engine-trained runs have another precision, whose lanes the figure does not measure).

For the whole study: the wall time from the first run's start to the last run's end, wall / bound (and at the
padded width), and, with ``--cpu-log`` (lines ``EPOCH LOAD1 LOAD5 LOAD15 cpu USER NICE SYSTEM IDLE IOWAIT IRQ
SOFTIRQ STEAL ...``, a sample of ``/proc/stat`` every few seconds taken while the study ran alone), the
machine's busy CPU over the study's wall (core use) and CPU / (updates x ns): wall / bound = (CPU / (updates
x ns)) / core use, the cost over the kernel with every lane busy at each run's own width (idle lanes, padding,
search, simulation, the service) against the cores left idle.

Lane use and core use per protocol (issue 25 item 3) cannot be computed from the store: a run's row keeps its
worker, claim and finish times and wall seconds, and neither CPU time nor the engine's lane steps (those are
a task's ``execute_many`` stats, never stored), and a task's lanes and process are shared by the protocols
its batch mixes. Only the study's core use (the CPU log) is reported; ``bench.study_bound`` (the process
pool) reports lane use; ``bench.study_timeline``'s figures from the claim stamps count runs in flight per
batch, not lanes or CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from motionlearn.learning.nn.engine import call_width, engine_supports, rule_key
from motionlearn.learning.progress import presentations
from motionlearn.study.batched import Job, network_widths
from motionlearn.study.experiment import plan
from services.store import open_store

USER_HZ = os.sysconf("SC_CLK_TCK")
BUSY_FIELDS = (0, 1, 2, 5, 6, 7)
"""user, nice, system, irq, softirq, steal of a ``/proc/stat`` cpu line (idle and iowait are not busy)."""

NsKey = tuple[tuple[int, ...], int]
"""(hidden sizes, input width): what the lane kernel's ns per update is measured at."""


def key_text(key: NsKey) -> str:
    """``[8, 8]@4``: a (hidden, width) key in the output and the JSON."""
    return f"{list(key[0])}@{key[1]}"


@dataclass
class ProtocolWork:
    protocol: str
    runs: int = 0
    own: dict[NsKey, int] = field(default_factory=dict)
    """Pattern updates of the engine-trained runs by (hidden, the run's own call width)."""
    padded: dict[NsKey, int] = field(default_factory=dict)
    """The same updates by (hidden, the study's padded width of the run's network rule)."""
    not_engine_runs: int = 0
    precisions: set[str] = field(default_factory=set)
    run_seconds: float = 0.0
    first_start: datetime | None = None
    last_end: datetime | None = None

    @property
    def updates(self) -> int:
        return sum(self.own.values())

    def add_run(self, run: Any, updates: int, keys: tuple[NsKey, NsKey] | None, precision: str = "") -> None:
        """Count one succeeded run: its pattern updates at ``keys`` (own, padded); None: not engine-trained."""
        self.runs += 1
        if keys is None:
            self.not_engine_runs += 1
        elif updates:
            own, padded = keys
            self.own[own] = self.own.get(own, 0) + updates
            self.padded[padded] = self.padded.get(padded, 0) + updates
            self.precisions.add(precision)
        self.run_seconds += float(run.wall_seconds or 0.0)
        if run.started_at is not None and (self.first_start is None or run.started_at < self.first_start):
            self.first_start = run.started_at
        if run.finished_at is not None and (self.last_end is None or run.finished_at > self.last_end):
            self.last_end = run.finished_at


def run_keys(cell: Any, widths: dict[tuple, int]) -> tuple[NsKey, NsKey] | None:
    """A run of ``cell``: (hidden, its own call width) and (hidden, the study's padded width of its rule, from
    ``network_widths``); None for a network the lane engine does not train."""
    network = cell.config.network
    if not engine_supports(network):  # an rbf network (fitted whole, no hidden), torch-batch...
        return None
    hidden = tuple(int(h) for h in network.hidden)
    own = call_width(cell.config.robot.joints, network)
    return (hidden, own), (hidden, max(own, widths.get(rule_key(network), own)))


def read_store(url: str) -> tuple[dict[str, ProtocolWork], dict[tuple, int]]:
    """Per protocol its work (every succeeded run); the study's padded engine widths by network rule."""
    store = open_store(url)
    seen: list[tuple[str, Any, Any, int]] = []  # (protocol, cell, run, pattern updates)
    jobs: list[Job] = []
    try:
        infos, _ = store.list_experiments(limit=10_000, descending=False)
        for info in infos:
            cells = plan(info.spec)
            results = store.experiment_results(info.id)
            for run in store.list_runs(info.id, status="succeeded"):
                cell = cells[run.cell_index]
                result = results.get((run.cell_index, run.run_index))
                records = list((result.records if result is not None else {}).get("trained", []))
                updates = int(sum(presentations(r)[0] for r in records))
                seen.append((info.spec.protocol, cell, run, updates))
                if updates and engine_supports(cell.config.network):  # trained networks widen their rule's engine
                    jobs.append(Job(info.spec, run.cell_index, run.run_index, cells))
    finally:
        store.close()
    widths = network_widths(jobs)
    works: dict[str, ProtocolWork] = {}
    for protocol, cell, run, updates in seen:
        work = works.setdefault(protocol, ProtocolWork(protocol))
        work.add_run(run, updates, run_keys(cell, widths), str(getattr(cell.config.network, "precision", "")))
    return works, widths


def read_cpu_log(path: Path) -> list[tuple[float, float, float]]:
    """(epoch seconds, load average, busy CPU seconds since boot) per sample."""
    rows = []
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) < 8 or parts[4] != "cpu":
            continue
        ticks = [int(v) for v in parts[5:]]
        rows.append((float(parts[0]), float(parts[1]), sum(ticks[i] for i in BUSY_FIELDS) / USER_HZ))
    return rows


def cpu_between(rows: list[tuple[float, float, float]], t0: float, t1: float) -> tuple[float, float, float]:
    """(busy CPU seconds, seconds covered, max load) between the samples nearest inside [t0, t1]."""
    inside = [r for r in rows if t0 - 30 <= r[0] <= t1 + 30]
    if len(inside) < 2:
        raise ValueError(f"the CPU log has {len(inside)} sample(s) around the study ({t0:.0f}..{t1:.0f})")
    return inside[-1][2] - inside[0][2], inside[-1][0] - inside[0][0], max(r[1] for r in inside)


def parse_span(text: str) -> tuple[datetime, datetime]:
    """``FROM/TO`` (ISO times, UTC unless they say otherwise) as aware datetimes; ValueError naming the text."""
    try:
        a, b = (datetime.fromisoformat(part.strip()) for part in text.split("/"))
    except ValueError:
        raise ValueError(f"--stopped {text!r}: give FROM/TO, two ISO times") from None
    a, b = (t if t.tzinfo else t.replace(tzinfo=timezone.utc) for t in (a, b))
    if b <= a:
        raise ValueError(f"--stopped {text!r}: TO is not after FROM")
    return a, b


def active_spans(t0: datetime, t1: datetime, gaps: list[tuple[datetime, datetime]]) -> list[tuple[datetime, datetime]]:
    """[t0, t1] without the gaps (sorted, merged where they overlap)."""
    spans, start = [], t0
    for a, b in sorted(gaps):
        if b <= start or a >= t1:
            continue
        if a > start:
            spans.append((start, a))
        start = max(start, b)
    if start < t1:
        spans.append((start, t1))
    return spans


def parse_ns(items: list[str]) -> dict[tuple[tuple[int, ...], int | None], float]:
    """``--ns`` items: ``HIDDEN@WIDTH=NS`` (``8,8@4=170``), or ``HIDDEN=NS`` (width None: the study's padded
    width of that hidden size); ValueError naming a malformed item."""
    out: dict[tuple[tuple[int, ...], int | None], float] = {}
    for item in items:
        key, eq, value = item.partition("=")
        hidden, at, width = key.partition("@")
        try:
            if not eq:
                raise ValueError
            out[(tuple(int(v) for v in hidden.strip("[]() ").split(",")), int(width) if at else None)] = float(value)
        except ValueError:
            raise ValueError(f"--ns {item!r}: give HIDDEN@WIDTH=NS (e.g. 8,8@4=170.0) or HIDDEN=NS") from None
    return out


def resolve_ns(given: dict[tuple[tuple[int, ...], int | None], float], widths: dict[tuple, int]) -> dict[NsKey, float]:
    """``parse_ns``'s items as (hidden, width) keys: ``HIDDEN=NS`` at each padded width the study's rules of that
    hidden size have (``widths``: ``network_widths``'); an explicit ``HIDDEN@WIDTH`` wins."""
    out: dict[NsKey, float] = {}
    for (hidden, width), ns in given.items():
        if width is None:
            for key, padded in widths.items():
                if tuple(int(h) for h in key[0]) == hidden:
                    out.setdefault((hidden, padded), ns)
    for (hidden, width), ns in given.items():
        if width is not None:
            out[(hidden, width)] = ns
    return out


def bound_seconds(updates: dict[NsKey, int], ns: dict[NsKey, float], cores: int) -> float:
    """Pattern updates x ns per update at each one's (hidden, width), over the cores."""
    return sum(n * ns[key] * 1e-9 for key, n in updates.items()) / cores


def _ratio(a: float, b: float) -> float:
    return a / b if b else float("nan")


def measured_ns(key: NsKey, repeats: int) -> float:
    """``bench.study_bound.full_lane_ns`` at this (hidden, width): the kernel's CPU ns per update, every lane busy."""
    from bench.study_bound import full_lane_ns

    h1, h2 = key[0]
    return full_lane_ns((h1, h2), key[1], repeats=repeats)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", type=Path, help="the embedded service's data folder (motionlearn.sqlite inside)")
    ap.add_argument("--cpu-log", type=Path, help="a /proc/stat sample log taken while the study ran (module doc)")
    ap.add_argument("--cores", type=int, default=os.cpu_count() or 1)
    ap.add_argument(
        "--ns",
        nargs="*",
        default=[],
        help="HIDDEN@WIDTH=NS, e.g. 8,8@4=170.0: no measurement for that hidden size at that input width; "
        "HIDDEN=NS: at the study's padded width of that size",
    )
    ap.add_argument(
        "--stopped",
        nargs="*",
        default=[],
        metavar="FROM/TO",
        help="ISO UTC times (e.g. 2026-12-25T08:10:00/2026-12-26T00:05:00): the study was stopped between them (a "
        "study over two sessions); the wall time and the CPU log leave those spans out",
    )
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    db = args.data_dir / "motionlearn.sqlite"
    if not db.is_file():
        ap.error(f"no store in {args.data_dir} (no motionlearn.sqlite)")
    works, widths = read_store(f"sqlite:///{db.resolve()}")
    try:
        given = resolve_ns(parse_ns(args.ns), widths)
        gaps = [parse_span(text) for text in args.stopped]
    except ValueError as exc:
        ap.error(str(exc))
    needed = sorted({key for p in works.values() for key in (*p.own, *p.padded)})
    load0 = os.getloadavg()[0]
    ns = {key: given[key] if key in given else measured_ns(key, args.repeats) for key in needed}
    padded_of = [key_text(k) for k in sorted({(tuple(int(h) for h in key[0]), w) for key, w in widths.items()})]
    print(
        "full-lane ns per update (lanes busy), per hidden sizes @ input width the study's runs need: "
        + ", ".join(f"{key_text(k)}: {v:.1f}" + (" (given)" if k in given else "") for k, v in ns.items())
        + "; the study's padded widths: "
        + ", ".join(padded_of)
        + f"; load {load0:.2f} -> {os.getloadavg()[0]:.2f}"
    )
    precisions = sorted(set().union(*(p.precisions for p in works.values())) - {"float64"})
    if precisions:
        print(f"  note: the ns are measured at float64; the study's engine-trained runs also have {precisions}")
    rows: list[dict[str, Any]] = []
    starts, ends = [], []
    for p in works.values():
        bound = bound_seconds(p.own, ns, args.cores)
        padded = bound_seconds(p.padded, ns, args.cores)
        span = (p.last_end - p.first_start).total_seconds() if p.first_start and p.last_end else 0.0
        if p.first_start and p.last_end:
            starts.append(p.first_start)
            ends.append(p.last_end)
        rows.append(
            {
                "protocol": p.protocol,
                "runs": p.runs,
                "not_engine_runs": p.not_engine_runs,
                "updates": p.updates,
                "updates_by_width": {key_text(k): n for k, n in sorted(p.own.items())},
                "updates_by_padded_width": {key_text(k): n for k, n in sorted(p.padded.items())},
                "bound_s": bound,
                "bound_padded_s": padded,
                "span_s": span,
                "span_ratio": _ratio(span, bound),
                "span_ratio_padded": _ratio(span, padded),
                "run_seconds": p.run_seconds,
                "start": p.first_start.isoformat() if p.first_start else None,
                "end": p.last_end.isoformat() if p.last_end else None,
            }
        )
    if not starts:
        ap.error(f"no succeeded run in {db}")
    t0, t1 = min(starts), max(ends)
    spans = active_spans(t0, t1, gaps)
    wall = sum((b - a).total_seconds() for a, b in spans)
    updates = sum(r["updates"] for r in rows)
    bound = sum(r["bound_s"] for r in rows)
    padded = sum(r["bound_padded_s"] for r in rows)
    not_engine = sum(r["not_engine_runs"] for r in rows)
    out: dict[str, Any] = {
        "data_dir": str(args.data_dir),
        "cores": args.cores,
        "ns_per_update": {key_text(k): v for k, v in ns.items()},
        "ns_given": sorted(key_text(k) for k in given),
        "padded_widths": padded_of,
        "wall_s": wall,
        "updates": updates,
        "not_engine_runs": not_engine,
        "bound_s": bound,
        "ratio": _ratio(wall, bound),
        "bound_padded_s": padded,
        "ratio_padded": _ratio(wall, padded),
        "stopped": [[a.isoformat(), b.isoformat()] for a, b in gaps],
        "start": t0.isoformat(),
        "end": t1.isoformat(),
        "protocols": rows,
        "measured_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    print(
        f"study: {t0:%Y-%m-%d %H:%M:%S} -> {t1:%H:%M:%S} UTC, wall {wall:.0f} s ({wall / 60:.1f} min), "
        f"{updates:,} pattern updates"
        + (f" ({not_engine} runs not engine-trained, not in the bound)" if not_engine else "")
        + f"; bound {bound:.0f} s ({bound / 60:.1f} min) = updates x ns at each run's own call width / "
        f"{args.cores} cores, wall / bound {out['ratio']:.2f} (the ratios use this bound: padding to a batch's "
        f"wider calls is waste); at the study's padded width: bound {padded:.0f} s, wall / bound "
        f"{out['ratio_padded']:.2f}"
    )
    if args.cpu_log:
        samples = read_cpu_log(args.cpu_log)
        busy, covered, load_max = 0.0, 0.0, 0.0
        for a, b in spans:
            one = cpu_between(samples, a.timestamp(), b.timestamp())
            busy, covered, load_max = busy + one[0], covered + one[1], max(load_max, one[2])
        core_use = busy / max(covered * args.cores, 1e-9)
        cpu_ratio = busy / max(bound * args.cores, 1e-9)
        cpu_ratio_padded = busy / max(padded * args.cores, 1e-9)
        out.update(
            cpu_s=busy, core_use=core_use, cpu_ratio=cpu_ratio, cpu_ratio_padded=cpu_ratio_padded, load_max=load_max
        )
        print(
            f"  the machine's busy CPU {busy:.0f} s over {covered:.0f} s: core use {core_use:.1%}; "
            f"CPU / (updates x ns) {cpu_ratio:.2f} (wall / bound = {cpu_ratio:.2f} / {core_use:.2f}; at the "
            f"study's padded width {cpu_ratio_padded:.2f}); load at most {load_max:.2f}"
        )
    print("  per protocol (its lane and core use are not in the store: module doc); at the study's padded width in ()")
    for r in rows:
        print(
            f"  {r['protocol']:<17}{r['runs']:>4} runs {r['updates']:>16,} updates  bound {r['bound_s']:8.0f} s "
            f"({r['bound_padded_s']:8.0f} s)  span {r['span_s']:7.0f} s  span / bound {r['span_ratio']:6.2f} "
            f"({r['span_ratio_padded']:5.2f})  run time {r['run_seconds']:9.0f} s"
            + (f"  {r['not_engine_runs']} not engine-trained" if r["not_engine_runs"] else "")
        )
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    main()
