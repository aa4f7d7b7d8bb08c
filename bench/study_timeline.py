"""Where a study's wall time went, read from its service database: per experiment, how busy the cores and
the batches' lanes were.

``python -m bench.study_timeline DATA_DIR [--cpus 2]`` (DATA_DIR: the folder of motionlearn.sqlite, e.g. a
``reproduce --out DIR``'s ``DIR/data``; the file is opened read-only, so a running study is not disturbed).

A batch is the runs one claim took together (they share ``started_at``: one transaction) and one Ray task
trains them on one core, from its claim to the last of its runs' finish. Per experiment:

- ``wall``: its first claim to its last finish;
- ``core use``: the batches' busy time / (cpus x wall), the share of the cores its batches kept busy
  (another experiment's batches may fill the rest: the study is submitted ahead);
- ``lane use``: the runs' own time / the batches' size x busy time: the share of a batch's lanes still
  training (a batch whose last run is left trains one lane). A run's own time is its ``wall_seconds``
  (measured inside the task: a batch writes its runs' results when it ends, so their finish stamps are
  the batch's), else claim to finish.

Times are the store's claim and finish stamps (attempts that were retried count from their last claim).
"""

from __future__ import annotations

import argparse
import sqlite3
from collections import defaultdict
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path


@dataclass(frozen=True)
class Timeline:
    protocol: str
    experiment_id: str
    start: float
    runs: int
    batches: int
    wall: float
    busy: float  # sum over batches of (last finish - claim)
    lane_time: float  # sum over runs of (finish - claim)
    lane_span: float  # sum over batches of size x (last finish - claim)

    def core_use(self, cpus: int) -> float:
        return self.busy / (cpus * self.wall) if self.wall > 0 else float("nan")

    @property
    def lane_use(self) -> float:
        return self.lane_time / self.lane_span if self.lane_span > 0 else float("nan")


def _t(value: str) -> float:
    return datetime.fromisoformat(value).timestamp()


def timelines(rows: list[tuple]) -> list[Timeline]:
    """rows: (experiment_id, protocol, started_at, finished_at, wall_seconds or None) of the finished runs."""
    by_experiment: dict[tuple[str, str], dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    own: dict[tuple[str, str], float] = defaultdict(float)
    for experiment_id, protocol, started, finished, wall in rows:
        by_experiment[(protocol, experiment_id)][started].append(_t(finished))
        own[(protocol, experiment_id)] += float(wall) if wall is not None else _t(finished) - _t(started)
    out = []
    for (protocol, experiment_id), batches in by_experiment.items():
        starts = {s: _t(s) for s in batches}
        first = min(starts.values())
        last = max(max(f) for f in batches.values())
        busy = sum(max(f) - starts[s] for s, f in batches.items())
        lane_time = min(own[(protocol, experiment_id)], sum(sum(x - starts[s] for x in f) for s, f in batches.items()))
        lane_span = sum(len(f) * (max(f) - starts[s]) for s, f in batches.items())
        out.append(
            Timeline(
                protocol,
                experiment_id,
                first,
                sum(len(f) for f in batches.values()),
                len(batches),
                last - first,
                busy,
                lane_time,
                lane_span,
            )
        )
    return sorted(out, key=lambda t: t.start)


def read(data_dir: Path) -> list[Timeline]:
    path = Path(data_dir) / "motionlearn.sqlite"
    with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as db:
        rows = db.execute(
            "SELECT r.experiment_id, e.protocol, r.started_at, r.finished_at, r.wall_seconds FROM runs r "
            "JOIN experiments e ON e.id = r.experiment_id "
            "WHERE r.status = 'succeeded' AND r.started_at IS NOT NULL AND r.finished_at IS NOT NULL"
        ).fetchall()
    return timelines(rows)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("data_dir", type=Path)
    parser.add_argument("--cpus", type=int, default=2, help="cores the study ran on")
    args = parser.parse_args(argv)
    found = read(args.data_dir)
    print(f"{'protocol':18} {'experiment':12} {'runs':>5} {'batches':>7} {'wall s':>8} {'core use':>8} {'lane use':>8}")
    for t in found:
        print(
            f"{t.protocol:18} {t.experiment_id:12} {t.runs:5d} {t.batches:7d} {t.wall:8.0f} "
            f"{t.core_use(args.cpus):8.0%} {t.lane_use:8.0%}"
        )
    if found:
        span = max(t.start + t.wall for t in found) - min(t.start for t in found)
        busy = sum(t.busy for t in found)
        print(
            f"the study: {span:.0f} s from the first claim to the last finish; batches busy {busy:.0f} s "
            f"= {busy / (args.cpus * span):.0%} of {args.cpus} cores"
        )


if __name__ == "__main__":
    main()
