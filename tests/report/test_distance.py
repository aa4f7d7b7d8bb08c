"""report.distance: the ablation's distance table, against values computed here by hand (numpy, scipy)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from motionlearn.report import ablations as ab
from motionlearn.report.distance import markdown, summary

RUNS = 5


@pytest.fixture(scope="module")
def plan():
    return ab.make_plan(
        fields=["targets.sampler=front-half-plane", "targets.sampler=joint-space"],
        protocols=["nn-independent", "nn-dependent", "nn-seeded"],
        joints=[3],
        runs=RUNS,
        sets={"network.precision": "float32-fma"},
    )


def fake(plan, seed=0):
    """Every experiment's runs with chosen metrics: TS_Total and DT_m drawn per (protocol, value, run)."""
    rng = np.random.default_rng(seed)
    out, table = {}, {}
    for key, spec in plan.baselines.items():
        ts, dt = rng.integers(40, 80, RUNS).astype(float), rng.uniform(20, 200, RUNS)
        out[spec.to_json()] = {(0, r): {"TS_Total": ts[r], "DT_m": dt[r]} for r in range(RUNS)}
        table[(key.protocol, None)] = (ts, dt)
    for a in plan.ablations:
        runs = {}
        for i, value in enumerate(a.values):
            ts, dt = rng.integers(40, 80, RUNS).astype(float), rng.uniform(20, 200, RUNS)
            runs.update(
                {(i, r): {"TS_Total": ts[r], "DT_m": dt[r], "neighbour_jump_deg": 100.0 + r} for r in range(RUNS)}
            )
            table[(a.cell.protocol, value)] = (ts, dt)
        out[a.spec.to_json()] = runs
    return out, table


def test_one_row_per_value_with_each_protocols_distance_and_the_per_run_ratio(plan):
    metrics, table = fake(plan)
    entries = summary(plan, metrics)
    assert sorted(e["value"] for e in entries) == ["front-half-plane", "joint-space"]
    for e in entries:
        assert e["field"] == "targets.sampler" and e["default"] == "workspace" and e["joints"] == 3
        assert set(e["metrics"]) == {"nn-independent", "nn-dependent", "nn-seeded"}
        for protocol, got in e["metrics"].items():
            base_dt, alt_dt = table[(protocol, None)][1], table[(protocol, e["value"])][1]
            assert got["DT_m"]["default"]["mean"] == pytest.approx(base_dt.mean())
            assert got["DT_m"]["alternative"]["mean"] == pytest.approx(alt_dt.mean())
            assert got["DT_m"]["p"] == pytest.approx(stats.wilcoxon(alt_dt, base_dt).pvalue)
        # the ratio, per run r: independent's TS_Total over dependent's, on both sides
        before = table[("nn-independent", None)][0] / table[("nn-dependent", None)][0]
        after = table[("nn-independent", e["value"])][0] / table[("nn-dependent", e["value"])][0]
        assert e["ratio"]["default"]["mean"] == pytest.approx(before.mean())
        assert e["ratio"]["alternative"]["mean"] == pytest.approx(after.mean())
        assert e["ratio"]["diff"] == pytest.approx((after - before).mean())
        assert e["ratio"]["p"] == pytest.approx(stats.wilcoxon(after, before).pvalue)


def test_a_metric_missing_on_one_side_is_left_out_and_the_table_shows_a_dash(plan):
    metrics, table = fake(plan)
    entries = summary(plan, metrics)
    # the baselines have no neighbour_jump_deg: no pair, so no statistics for it
    assert all("neighbour_jump_deg" not in m for e in entries for m in e["metrics"].values())
    lines = markdown(entries)
    assert lines[1] == "## What the distance depends on"
    rows = [line for line in lines if line.startswith("| `targets.sampler`")]
    assert len(rows) == 2
    cells = rows[0].split(" | ")
    assert len(cells) == 2 + 3 * 3 + 1
    before, after = table[("nn-dependent", None)][1].mean(), table[("nn-dependent", "front-half-plane")][1].mean()
    assert f"{before:.4g} -> {after:.4g}" in rows[0]
    assert cells[8] == "-"  # jump (deg) independent: missing


def test_without_both_structures_there_is_no_ratio():
    plan = ab.make_plan(
        fields=["targets.sampler=joint-space"],
        protocols=["nn-dependent", "nn-seeded"],
        joints=[2],
        runs=RUNS,
        sets={"network.precision": "float32-fma"},
    )
    metrics, _ = fake(plan, seed=1)
    [entry] = summary(plan, metrics)
    assert entry["ratio"] is None and set(entry["metrics"]) == {"nn-dependent", "nn-seeded"}
    assert markdown([entry])[-1].endswith("| - |")
