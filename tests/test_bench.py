"""The benchmark entry point still runs against the code it measures (its timings are not tested: timing
belongs in bench/, not in tests): ``python -m bench --quick`` runs every bench at its tiniest sizes, the
services included, and what each bench checks for equality (the same numbers by another path) must hold."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EVERY_BENCH = {"sim", "haea", "trainer", "service", "service_batch", "nn_runs"}


@pytest.mark.slow
def test_python_m_bench_quick_runs_every_bench(tmp_path):
    """The smoke test of every bench: no bench fails, each one's figures and ratios are there, and the
    equalities each bench checks on the way hold (batched = loop, table = simulate, SIMD = scalar bit for bit,
    service = library, batched worker = a task per run); bench.service_batch counts the runs of every page."""
    from bench.__main__ import BENCHES

    assert set(BENCHES) == EVERY_BENCH  # a new bench: add it here, and its --quick sizes
    out = tmp_path / "bench.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "bench", "--quick", "--json", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert not doc["failed"] and set(doc["figures"]) == EVERY_BENCH and doc["size"] == "quick", doc["failed"]
    assert "== ratios" in proc.stdout and all(f"bench.{name} " in proc.stdout.splitlines()[-1] for name in EVERY_BENCH)
    for prefix in ("sim:", "haea:", "trainer:", "service:", "service_batch:", "nn_runs:"):
        assert any(r["what"].startswith(prefix) for r in doc["ratios"]), prefix
    f = doc["figures"]
    assert f["sim"]["table_equals_simulate"]
    assert f["trainer"]["simd_equals_scalar_bitwise"] and f["trainer"]["weights_equal"]
    assert f["service"]["overhead"]["same_summary"]
    batch = f["service_batch"]
    assert batch["identical_summaries"]
    assert batch["one_run_a_task"]["runs"] == batch["batched"]["runs"] == batch["experiment"]["runs"]
    assert set(f["nn_runs"]) and all(row["wall_s"] > 0 for row in f["nn_runs"].values())


def test_study_timeline_counts_busy_cores_and_lanes_by_hand():
    """bench.study_timeline on a timeline written by hand: two batches claimed at t = 0 (one of two runs,
    one of one), finishing at 10 s and 20 s; the first batch's runs trained 10 s and 5 s of it."""
    from bench.study_timeline import timelines

    t0, t10, t20 = "2026-12-01 00:00:00", "2026-12-01 00:00:10", "2026-12-01 00:00:20"
    rows = [
        ("e1", "nn-x", t0, t10, 10.0),
        ("e1", "nn-x", t0, t10, 5.0),
        ("e1", "nn-x", "2026-12-01 00:00:00.000001", t20, None),
    ]  # another claim: its own batch
    (timeline,) = timelines(rows)
    assert (timeline.runs, timeline.batches) == (3, 2)
    assert abs(timeline.wall - 20.0) < 1e-3 and abs(timeline.busy - 30.0) < 1e-3
    assert abs(timeline.core_use(2) - 30.0 / 40.0) < 1e-4
    assert abs(timeline.lane_use - (10 + 5 + 20) / (2 * 10 + 1 * 20)) < 1e-4


def test_cell_means_is_the_mean_and_sample_std_of_each_runs_metrics():
    """bench.cell_means against the runs themselves: each cell's row is mean ± std (ddof 1) over runs."""
    import numpy as np

    from bench.cell_means import table
    from motionlearn.study.experiment import execute_run, plan
    from motionlearn.core.spec import ExperimentSpec

    sets = {"targets.count": 2}
    lines = table("haea-controller", 2, 3, sets)
    rows = [line for line in lines if line.startswith("| 2 DOF")]
    assert len(rows) == 4 and len(lines) == 2 + 12 + 1  # four variants a DOF; header, 12 cells, the footer
    spec = ExperimentSpec(protocol="haea-controller", runs=2, seed=3, set=sets)
    cells = plan(spec)
    distances = [execute_run(spec, 1, r, cells=cells).metrics["distance"] for r in (0, 1)]
    cols = [c.strip() for c in rows[1].strip("|").split("|")]
    assert cols[2] == f"{np.mean(distances):.4g} ± {np.std(distances, ddof=1):.2g}"
    assert [c.strip() for c in rows[0].strip("|").split("|")][6].startswith("0.175")


def test_eta_errors_by_hand():
    """bench.eta: the ETA at each mark is elapsed / share, its error (ETA - finish) / finish; late is the run's
    share still to go when the share first reached 95 %; after, its share after the last target."""
    from bench.eta import errors, runs_alike

    points = [
        (10.0, 0.5, 0.1),
        (25.0, 0.96, 0.25),
        (50.0, 0.97, 0.5),
        (75.0, 0.98, 0.96),
        (90.0, 0.99, 0.99),
        (100.0, 1.0, 1.0),
    ]
    targets, work = errors(points, 1), errors(points, 2)
    assert targets["25%"] == pytest.approx((25 / 0.96 - 100) / 100) and work["25%"] == pytest.approx(0.0)
    assert targets["50%"] == pytest.approx((50 / 0.97 - 100) / 100) and work["50%"] == pytest.approx(0.0)
    assert targets["late"] == pytest.approx(0.75) and work["late"] == pytest.approx(0.25)
    assert targets["after"] == pytest.approx(0.1)
    progress = {
        "runs_done": 2,
        "runs_total": 10,
        "runs_running": 4,
        "running": {"done": 300, "total": 320, "work_done": 1.0, "work_total": 4.0},
    }
    assert runs_alike(progress) == pytest.approx((2 + 4 * 300 / 320) / 10)
    assert runs_alike(progress, "work_done", "work_total") == pytest.approx((2 + 4 * 0.25) / 10)


def test_loop_probe_sees_a_held_loop_and_who_holds_it(tmp_path):
    """bench.loop_probe: a callback that holds the event loop 150 ms shows as a late wake-up of the ticker
    (``lag``) and, while it holds, as a ``stall`` whose stack of the main thread names the callback; a loop
    that only sleeps shows no such lag (a shorter one, on a loaded machine, may be real)."""
    import asyncio
    import time

    from bench.loop_probe import Probe

    def hold_the_loop() -> None:
        time.sleep(0.15)

    async def main(block: bool) -> None:
        probe.start()
        await asyncio.sleep(0.1)
        if block:
            hold_the_loop()
        await asyncio.sleep(0.1)
        probe.stop()

    for block in (False, True):
        path = tmp_path / f"probe-{block}.jsonl"
        probe = Probe(path)
        asyncio.run(main(block))
        time.sleep(0.05)  # the watchdog's last round
        events = [json.loads(line) for line in path.read_text().splitlines()]
        lags = [e for e in events if e["kind"] == "lag"]
        stalls = [e for e in events if e["kind"] == "stall"]
        if not block:
            assert all(e["ms"] < 140 for e in lags) and "hold_the_loop" not in path.read_text(), events
            continue
        assert len(lags) == 1 and 140 <= lags[0]["ms"] <= 400, lags
        main_stacks = [lines for e in stalls for name, lines in e["stacks"].items() if name.startswith("MainThread")]
        assert main_stacks and any("hold_the_loop" in line for line in main_stacks[0]), stalls


def test_study_store_counts_what_the_engine_counts(tmp_path, capsys):
    """bench.study_store reads a study's pattern updates from the records a real SQLite store keeps; on runs
    of two protocols trained in one engine stream, its count per protocol equals the engine's own counter
    (``execute_many``'s ``stats["updates"]``), and its bound is that count x the given ns over the cores."""
    from bench.study_store import cpu_between, main, read_cpu_log
    from motionlearn.core.spec import ExperimentSpec
    from motionlearn.study.batched import Job, execute_many, network_widths
    from motionlearn.study.experiment import plan
    from services.store import open_store

    small = {"robot.joints": 2, "training.size": 4, "network.max_iterations": 800, "training.test_targets": 4}
    specs = [
        ExperimentSpec.model_validate({"protocol": p, "runs": 2, "seed": 3, "set": {**small, "network.hidden": [4, 4]}})
        for p in ("nn-dependent", "nn-seeded")
    ]
    data = tmp_path / "data"
    data.mkdir()
    store = open_store(f"sqlite:///{data / 'motionlearn.sqlite'}", upgrade=True)
    infos = [store.create_experiment(spec, len(plan(spec)))[0] for spec in specs]
    claims = [c for info in infos for c in store.claim_runs("w", 60, 8, experiment_id=info.id, cell_index=0)]
    assert len(claims) == 4  # each protocol's first cell (2 joints); its other cells stay queued
    jobs = [Job(c.spec, c.cell_index, c.run_index, plan(c.spec), tag=c.run_id) for c in claims]
    stats: dict = {}
    results = execute_many(jobs, slots=len(jobs), widths=network_widths(jobs), stats=stats)
    for claim in claims:
        store.complete_run(claim, results[claim.run_id], 1.5)
    store.close()
    engine: dict[str, int] = {}
    for (tag, hidden), n in stats["updates"].items():
        assert hidden == (4, 4)
        engine[tag] = engine.get(tag, 0) + n
    assert sum(engine.values()) == stats["engine_updates"] > 0

    out = main([str(data), "--ns", "4,4=50", "--cores", "2"])
    by = {r["protocol"]: r for r in out["protocols"]}
    assert set(by) == {"nn-dependent", "nn-seeded"} and all(r["runs"] == 2 for r in by.values())
    assert {p: r["updates"] for p, r in by.items()} == engine
    assert out["updates"] == stats["engine_updates"]
    assert abs(out["bound_s"] - stats["engine_updates"] * 50e-9 / 2) < 1e-12
    assert all(r["run_seconds"] == 3.0 for r in by.values())
    assert "wall / bound" in capsys.readouterr().out

    # the CPU log: busy = user + nice + system + irq + softirq + steal, in clock ticks
    log = tmp_path / "cpu.log"
    hz = os.sysconf("SC_CLK_TCK")
    log.write_text(
        f"100 0.5 0.4 0.3 cpu  {hz} 0 0 {5 * hz} 7 0 0 0 0 0\n"
        "junk line\n"
        f"110 1.5 0.4 0.3 cpu  {3 * hz} {hz} {hz} {9 * hz} 99 0 0 {hz} 0 0\n"
    )
    rows = read_cpu_log(log)
    assert [r[:2] for r in rows] == [(100.0, 0.5), (110.0, 1.5)]
    assert cpu_between(rows, 100, 110) == (5.0, 10.0, 1.5)
    with pytest.raises(ValueError, match="1 sample"):
        cpu_between(rows[:1], 100, 110)


def test_study_store_leaves_out_the_spans_a_study_was_stopped():
    """A study over two sessions: its wall time is [first start, last end] without the stopped spans (clipped to
    the study, merged where they overlap)."""
    from datetime import datetime, timezone

    from bench.study_store import active_spans, parse_span

    def at(h: int, m: int = 0) -> datetime:
        return datetime(2026, 12, 25, h, m, tzinfo=timezone.utc)

    gap = parse_span("2026-12-25T08:00:00/2026-12-25T10:00:00")
    assert gap == (at(8), at(10))
    assert parse_span("2026-12-25T08:00+01:00/2026-12-25T08:30+01:00")[0] == at(7)  # an offset is kept
    spans = active_spans(at(6), at(11), [(at(9), at(10, 30)), gap, (at(5), at(5, 30)), (at(11, 30), at(12))])
    assert spans == [(at(6), at(8)), (at(10, 30), at(11))]
    assert active_spans(at(6), at(7), []) == [(at(6), at(7))]
    for bad in ("2026-12-25T08:00", "x/y", "2026-12-25T09:00/2026-12-25T08:00"):
        with pytest.raises(ValueError, match="--stopped"):
            parse_span(bad)
