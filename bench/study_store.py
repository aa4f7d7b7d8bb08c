"""A finished study's bound read from the service's store (issue 25 item 3, the service path).

Run: ``python -m bench.study_store DATA_DIR [--cpu-log FILE] [--cores N] [--ns HIDDEN=NS ...] [--repeats 3]
[--json PATH]``, alone, after the study (``motionlearn reproduce --data-dir DATA_DIR``).

``bench.study_bound`` runs a study on the process pool and counts the pattern updates in its engines; a study
made through the embedded service (the committed faithful report) keeps no engine counters, so this reads
the same count from what the store keeps of every run: each trained target's record (``epochs`` per joint,
the set it trained on, a failed sample's ``retrain_epochs``; ``motionlearn.learning.progress.presentations``
counts exactly what the engine counts, ``epochs.sum() x patterns`` per call; tests/bench/test_study_store.py
checks the two against each other on real runs). Per protocol and hidden size:

- **updates**: pattern updates (one joint's network shown one sample once);
- **bound**: updates x the lane kernel's ns per update with every lane busy, at that hidden size and the
  study's padded input width (``bench.study_bound.full_lane_ns``, measured in this process unless ``--ns``
  gives it), over the cores;
- **span**: the first run's start to the last run's end (protocols overlap: the service batches runs of
  several protocols that share a network rule in one task);
- **run time**: the runs' own wall seconds summed.

For the whole study: the wall time from the first run's start to the last run's end, wall / bound, and, with
``--cpu-log`` (lines ``EPOCH LOAD1 LOAD5 LOAD15 cpu USER NICE SYSTEM IDLE IOWAIT IRQ SOFTIRQ STEAL ...``, a
sample of ``/proc/stat`` every few seconds taken while the study ran alone), the machine's busy CPU over
the study's wall (core use) and CPU / (updates x ns): wall / bound = (CPU / (updates x ns)) / core use,
the cost over the kernel with every lane busy (idle lanes, padding, search, simulation, the service)
against the cores left idle.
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

from motionlearn.learning.progress import presentations
from motionlearn.study.batched import Job, network_widths
from motionlearn.study.experiment import plan
from services.store import open_store

USER_HZ = os.sysconf("SC_CLK_TCK")
BUSY_FIELDS = (0, 1, 2, 5, 6, 7)
"""user, nice, system, irq, softirq, steal of a ``/proc/stat`` cpu line (idle and iowait are not busy)."""


@dataclass
class ProtocolWork:
    protocol: str
    runs: int = 0
    updates: dict[tuple[int, ...], int] = field(default_factory=dict)
    run_seconds: float = 0.0
    first_start: datetime | None = None
    last_end: datetime | None = None

    def add_run(self, hidden: tuple[int, ...], records: list[dict[str, Any]], run: Any) -> int:
        """Count one succeeded run; returns its pattern updates."""
        self.runs += 1
        n = int(sum(presentations(r)[0] for r in records))
        if n:
            self.updates[hidden] = self.updates.get(hidden, 0) + n
        self.run_seconds += float(run.wall_seconds or 0.0)
        if run.started_at is not None and (self.first_start is None or run.started_at < self.first_start):
            self.first_start = run.started_at
        if run.finished_at is not None and (self.last_end is None or run.finished_at > self.last_end):
            self.last_end = run.finished_at
        return n


def read_store(url: str) -> tuple[dict[str, ProtocolWork], dict[tuple, int], dict[tuple, tuple[int, ...]]]:
    """Per protocol its work (every succeeded run); the study's engine widths by rule and each rule's hidden."""
    store = open_store(url)
    try:
        infos, _ = store.list_experiments(limit=10_000, descending=False)
        works: dict[str, ProtocolWork] = {}
        jobs: list[Job] = []
        for info in infos:
            cells = plan(info.spec)
            work = works.setdefault(info.spec.protocol, ProtocolWork(info.spec.protocol))
            results = store.experiment_results(info.id)
            for run in store.list_runs(info.id, status="succeeded"):
                cell = cells[run.cell_index]
                result = results.get((run.cell_index, run.run_index))
                records = list((result.records if result is not None else {}).get("trained", []))
                if work.add_run(tuple(getattr(cell.config.network, "hidden", ())), records, run):  # trained networks
                    jobs.append(Job(info.spec, run.cell_index, run.run_index, cells))
        widths = network_widths(jobs)
        hidden_of = {key: tuple(key[0]) for key in widths}
        return works, widths, hidden_of
    finally:
        store.close()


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


def parse_ns(items: list[str]) -> dict[tuple[int, ...], float]:
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        out[tuple(int(v) for v in key.strip("[]() ").split(","))] = float(value)
    return out


def main(argv: list[str] | None = None) -> dict:
    from bench.study_bound import full_lane_ns

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", type=Path, help="the embedded service's data folder (motionlearn.sqlite inside)")
    ap.add_argument("--cpu-log", type=Path, help="a /proc/stat sample log taken while the study ran (module doc)")
    ap.add_argument("--cores", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--ns", nargs="*", default=[], help="HIDDEN=NS, e.g. 8,8=65.7: no measurement for that size")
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
    works, widths, hidden_of = read_store(f"sqlite:///{db.resolve()}")
    given = parse_ns(args.ns)
    load0 = os.getloadavg()[0]
    ns = {
        hidden_of[key]: given.get(hidden_of[key]) or full_lane_ns(hidden_of[key], width, repeats=args.repeats)
        for key, width in widths.items()
    }
    print(
        "full-lane ns per update (lanes busy, jobs padded to the study's widths "
        + ", ".join(f"{list(hidden_of[k])}: {w}" for k, w in widths.items())
        + "): "
        + ", ".join(f"{list(h)}: {v:.1f}" for h, v in ns.items())
        + ("" if not given else f" (given: {sorted(given)})")
        + f"; load {load0:.2f} -> {os.getloadavg()[0]:.2f}"
    )
    rows, starts, ends = [], [], []
    for p in works.values():
        bound = sum(n * ns[h] * 1e-9 for h, n in p.updates.items()) / args.cores
        span = (p.last_end - p.first_start).total_seconds() if p.first_start and p.last_end else 0.0
        if p.first_start and p.last_end:
            starts.append(p.first_start)
            ends.append(p.last_end)
        rows.append(
            {
                "protocol": p.protocol,
                "runs": p.runs,
                "updates": sum(p.updates.values()),
                "updates_by_hidden": {str(list(h)): n for h, n in p.updates.items()},
                "bound_s": bound,
                "span_s": span,
                "run_seconds": p.run_seconds,
                "start": p.first_start.isoformat() if p.first_start else None,
                "end": p.last_end.isoformat() if p.last_end else None,
            }
        )
    if not starts:
        ap.error(f"no succeeded run in {db}")
    t0, t1 = min(starts), max(ends)
    try:
        gaps = [parse_span(text) for text in args.stopped]
    except ValueError as exc:
        ap.error(str(exc))
    spans = active_spans(t0, t1, gaps)
    wall = sum((b - a).total_seconds() for a, b in spans)
    updates = sum(r["updates"] for r in rows)
    bound = sum(r["bound_s"] for r in rows)
    out: dict[str, Any] = {
        "data_dir": str(args.data_dir),
        "cores": args.cores,
        "ns_per_update": {str(list(h)): v for h, v in ns.items()},
        "wall_s": wall,
        "updates": updates,
        "bound_s": bound,
        "ratio": wall / bound if bound else float("nan"),
        "stopped": [[a.isoformat(), b.isoformat()] for a, b in gaps],
        "start": t0.isoformat(),
        "end": t1.isoformat(),
        "protocols": rows,
        "measured_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    print(
        f"study: {t0:%Y-%m-%d %H:%M:%S} -> {t1:%H:%M:%S} UTC, wall {wall:.0f} s ({wall / 60:.1f} min), "
        f"{updates:,} pattern updates, bound {bound:.0f} s ({bound / 60:.1f} min) = updates x ns / {args.cores} "
        f"cores, wall / bound {out['ratio']:.2f}"
    )
    if args.cpu_log:
        samples = read_cpu_log(args.cpu_log)
        busy, covered, load_max = 0.0, 0.0, 0.0
        for a, b in spans:
            one = cpu_between(samples, a.timestamp(), b.timestamp())
            busy, covered, load_max = busy + one[0], covered + one[1], max(load_max, one[2])
        core_use = busy / max(covered * args.cores, 1e-9)
        cpu_ratio = busy / max(bound * args.cores, 1e-9)
        out.update(cpu_s=busy, core_use=core_use, cpu_ratio=cpu_ratio, load_max=load_max)
        print(
            f"  the machine's busy CPU {busy:.0f} s over {covered:.0f} s: core use {core_use:.1%}; "
            f"CPU / (updates x ns) {cpu_ratio:.2f} (wall / bound = {cpu_ratio:.2f} / {core_use:.2f}); "
            f"load at most {load_max:.2f}"
        )
    for r in rows:
        ratio = r["span_s"] / r["bound_s"] if r["bound_s"] else float("nan")
        r["span_ratio"] = ratio
        print(
            f"  {r['protocol']:<17}{r['runs']:>4} runs {r['updates']:>16,} updates  bound {r['bound_s']:8.0f} s  "
            f"span {r['span_s']:7.0f} s  span / bound {ratio:6.2f}  run time {r['run_seconds']:9.0f} s"
        )
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    main()
