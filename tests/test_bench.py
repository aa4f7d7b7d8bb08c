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
    of three protocols trained in one engine stream (nn-independent's calls 2 inputs wide, nn-dependent's and
    nn-learners' gaussian-mlp cell's 3, nn-learners' rbf cell not engine-trained), its count per protocol
    equals the engine's own counter (``execute_many``'s ``stats["updates"]``), its bound is each run's engine
    count x the ns given at that run's own width over the cores, summed here run by run, and its bound at the
    study's padded width charges every run the widest (3) call's ns."""
    from bench.study_store import cpu_between, main, read_cpu_log
    from motionlearn.core.spec import ExperimentSpec
    from motionlearn.learning.progress import presentations
    from motionlearn.study.batched import Job, execute_many, network_widths
    from motionlearn.study.experiment import plan
    from services.store import open_store

    small = {"robot.joints": 2, "training.size": 4, "network.max_iterations": 800, "training.test_targets": 4}
    specs = [
        ExperimentSpec.model_validate({"protocol": p, "runs": 2, "seed": 3, "set": {**small, "network.hidden": [4, 4]}})
        for p in ("nn-independent", "nn-dependent", "nn-learners")
    ]
    data = tmp_path / "data"
    data.mkdir()
    store = open_store(f"sqlite:///{data / 'motionlearn.sqlite'}", upgrade=True)
    infos = [store.create_experiment(spec, len(plan(spec)))[0] for spec in specs]
    claims = [
        c
        for info in infos
        for cell in ((0, 1) if info.spec.protocol == "nn-learners" else (0,))
        for c in store.claim_runs("w", 60, 8, experiment_id=info.id, cell_index=cell)
    ]
    assert len(claims) == 8  # each protocol's first cell (2 joints), nn-learners' rbf cell too; the rest stay queued
    jobs = [Job(c.spec, c.cell_index, c.run_index, plan(c.spec), tag=c.run_id) for c in claims]
    stats: dict = {}
    results = execute_many(jobs, slots=len(jobs), widths=network_widths(jobs), stats=stats)
    for claim in claims:
        store.complete_run(claim, results[claim.run_id], 1.5)
    store.close()
    engine: dict[str, int] = {}  # per protocol
    for (tag, hidden), n in stats["updates"].items():
        assert hidden == (4, 4)
        engine[tag] = engine.get(tag, 0) + n
    assert sum(engine.values()) == stats["engine_updates"] > 0

    # the widths by hand: 2 target inputs; a dependent joint k also gets the k upstream joints' commands
    def own_width(claim) -> int | None:
        cfg = plan(claim.spec)[claim.cell_index].config
        if cfg.network.learner == "rbf":
            return None
        return 2 if cfg.network.structure == "independent" else 2 + cfg.robot.joints - 1

    widths = {c.run_id: own_width(c) for c in claims}
    assert sorted(widths.values(), key=str) == [2, 2, 3, 3, 3, 3, None, None]
    given = {2: 40.0, 3: 50.0}  # ns per update at (4, 4) and that width; the study's padded width is 3
    # the bound run by run: each run's updates from its own records (as returned, not read back), at its width
    by_hand: dict[str, float] = {}
    for c in claims:
        if widths[c.run_id] is not None:
            n = sum(presentations(r)[0] for r in results[c.run_id].records["trained"])
            by_hand[c.spec.protocol] = by_hand.get(c.spec.protocol, 0.0) + n * given[widths[c.run_id]] * 1e-9 / 2
    # and per protocol from the engine's counter: each protocol's engine-trained runs have one width here
    width_of = {c.spec.protocol: widths[c.run_id] for c in claims if widths[c.run_id] is not None}
    assert width_of == {"nn-independent": 2, "nn-dependent": 3, "nn-learners": 3}
    assert by_hand == pytest.approx({p: engine[p] * given[w] * 1e-9 / 2 for p, w in width_of.items()}, rel=1e-12)

    # HIDDEN@WIDTH=NS, and the old HIDDEN=NS: that size at the study's padded width
    out = main([str(data), "--ns", "4,4@2=40", "4,4=50", "--cores", "2"])
    assert out["ns_per_update"] == {"[4, 4]@2": 40.0, "[4, 4]@3": 50.0} and out["padded_widths"] == ["[4, 4]@3"]
    by = {r["protocol"]: r for r in out["protocols"]}
    assert set(by) == {"nn-independent", "nn-dependent", "nn-learners"}
    assert [(r["runs"], r["not_engine_runs"]) for r in out["protocols"]] == [(2, 0), (2, 0), (4, 2)]  # in order
    assert {p: r["updates"] for p, r in by.items()} == engine
    assert out["updates"] == stats["engine_updates"] and out["not_engine_runs"] == 2
    assert by["nn-independent"]["updates_by_width"] == {"[4, 4]@2": engine["nn-independent"]}
    assert by["nn-independent"]["updates_by_padded_width"] == {"[4, 4]@3": engine["nn-independent"]}
    assert by["nn-dependent"]["updates_by_width"] == {"[4, 4]@3": engine["nn-dependent"]}
    for p, r in by.items():
        assert r["bound_s"] == pytest.approx(by_hand[p], rel=1e-12), p
        assert r["bound_padded_s"] == pytest.approx(engine[p] * 50e-9 / 2, rel=1e-12), p
    assert out["bound_s"] == pytest.approx(sum(by_hand.values()), rel=1e-12)
    assert out["bound_padded_s"] == pytest.approx(stats["engine_updates"] * 50e-9 / 2, rel=1e-12)
    assert out["bound_s"] < out["bound_padded_s"]  # nn-independent's runs at 40 ns, not 50
    assert out["ratio"] == pytest.approx(out["wall_s"] / out["bound_s"])
    assert out["ratio_padded"] == pytest.approx(out["wall_s"] / out["bound_padded_s"])
    assert all(r["run_seconds"] == 1.5 * r["runs"] for r in by.values())
    printed = capsys.readouterr().out
    assert "wall / bound" in printed and "at the study's padded width" in printed and "2 not engine-trained" in printed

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


def test_study_store_ns_keys_and_networks_without_lanes():
    """--ns: HIDDEN@WIDTH=NS as given; HIDDEN=NS at every padded width the study's rules of that size have (an
    explicit width wins); a malformed item is an error. A network without hidden layers (the config's rbf
    variant) or that the engine does not support is no engine run: no (hidden, width) keys, no crash."""

    from bench.study_store import parse_ns, resolve_ns, run_keys
    from motionlearn.core.spec import ExperimentSpec
    from motionlearn.study.batched import Job, network_widths
    from motionlearn.study.experiment import plan

    given = parse_ns(["8,8@2=91.5", "[8, 8]=170", "6,6=118"])
    assert given == {((8, 8), 2): 91.5, ((8, 8), None): 170.0, ((6, 6), None): 118.0}
    rules = {((8, 8), "float64"): 4, ((8, 8), "float32"): 2, ((6, 6), "float64"): 3}  # rule_key: hidden first
    assert resolve_ns(given, rules) == {((8, 8), 4): 170.0, ((8, 8), 2): 91.5, ((6, 6), 3): 118.0}
    for bad in ("8,8", "8,8@x=1", "a=1", "8,8@4=fast"):
        with pytest.raises(ValueError, match="--ns"):
            parse_ns([bad])

    def first_cell(protocol: str, **sets):
        mlp = {"network.hidden": [8, 8]} if sets.get("network.learner") != "rbf" else {}  # rbf: no hidden
        spec = ExperimentSpec.model_validate(
            {"protocol": protocol, "runs": 1, "set": {"robot.joints": 3, **mlp, **sets}}
        )
        cells = plan(spec)
        return cells[0], Job(spec, 0, 0, cells)

    assert run_keys(first_cell("nn-independent", **{"network.learner": "rbf"})[0], {}) is None
    assert run_keys(first_cell("nn-independent", **{"network.trainer": "torch-batch"})[0], {}) is None
    dependent, job = first_cell("nn-dependent")
    assert run_keys(dependent, {}) == (((8, 8), 4), ((8, 8), 4))  # 2 + the 2 upstream joints
    independent, _ = first_cell("nn-independent")
    assert run_keys(independent, network_widths([job])) == (((8, 8), 2), ((8, 8), 4))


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
