"""Finding, tagging, comparing and estimating experiments: the API through a real uvicorn server and SQLite file.

Runs are completed through the store's queue calls with known numbers (tests/services/api/test_api.py's fake_result:
metric m of target t in cell c, run r = 10 c + t + r / 10 + index of m), so the aligned comparison and its
differences are checked against values written by hand, not against the code that computes them.
"""

from __future__ import annotations

import shutil
import sqlite3
from datetime import timedelta

import pytest
from scipy import stats as sp_stats

from motionlearn.study.estimate import estimate
from motionlearn.study.experiment import plan
from motionlearn.core.spec import ExperimentSpec
from services.api.schemas import experiment_out
from services.settings import Settings
from services.store import migrate
from services.store.abstract_store import ExperimentInfo
from tests.services.api.test_api import METRICS, PROTOCOL, complete_all, spec, submit


@pytest.fixture
def api(fresh_api):
    return fresh_api


def _ids(page: dict) -> list[str]:
    return [item["id"] for item in page["items"]]


def test_filter_search_and_sort(api):
    a = submit(api, spec(name="Sweep of the population")).json()["id"]
    b = submit(api, spec(name="rerun 50%_done", protocol="haea-convergence")).json()["id"]
    c = submit(api, spec(name="alpha")).json()["id"]
    api.http.patch(f"/experiments/{a}", json={"notes": "the week's SWEEP, seed 7\nsecond line"})
    api.http.patch(f"/experiments/{c}", json={"tags": ["week-51", "baseline"]})
    api.http.patch(f"/experiments/{b}", json={"tags": ["week-51"]})
    get = lambda **params: api.http.get("/experiments", params=params).json()  # noqa: E731
    assert _ids(get(protocol=PROTOCOL)) == [c, a]
    assert get(protocol="haea-convergence")["total"] == 1
    assert _ids(get(q="sweep")) == [a]  # case-insensitive, over name and notes
    assert _ids(get(q="second line")) == [a]  # notes
    assert _ids(get(q="50%_")) == [b] and get(q="%")["total"] == 1  # % and _ are literal, not LIKE's
    assert _ids(get(q=b[:6])) == [b]  # the id
    assert _ids(get(tag="week-51")) == [c, b] and _ids(get(tag="baseline")) == [c]
    assert get(tag="week")["total"] == 0  # a tag matches whole, never a prefix
    assert _ids(get(tag="week-51", protocol=PROTOCOL)) == [c]
    assert [i["name"] for i in get(sort="name", order="asc")["items"]] == [
        "alpha",
        "rerun 50%_done",
        "Sweep of the population",
    ]
    assert _ids(get(sort="created", order="asc")) == [a, b, c]
    assert [i["protocol"] for i in get(sort="protocol")["items"]] == [PROTOCOL, PROTOCOL, "haea-convergence"]
    page = get(sort="name", order="asc", limit=1, offset=1)
    assert page["total"] == 3 and _ids(page) == [b]
    for params, field in (({"sort": "size"}, "sort"), ({"order": "up"}, "order"), ({"q": "x" * 201}, "q")):
        r = api.http.get("/experiments", params=params)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", field], r.text


def test_patch_edits_name_tags_and_notes_only(api):
    created = submit(api, spec(name="first")).json()
    url = f"/experiments/{created['id']}"
    before = api.http.get(url)
    r = api.http.patch(url, json={"name": "renamed", "tags": ["b", "a", "b"], "notes": "line 1\n\tline 2"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert (body["name"], body["tags"], body["notes"]) == ("renamed", ["b", "a"], "line 1\n\tline 2")
    assert body["spec"] == before.json()["spec"]  # the spec is what was submitted, always
    assert body["version"] == before.json()["version"] + 1
    assert api.http.get(url, headers={"If-None-Match": before.headers["ETag"]}).status_code == 200
    same = api.http.patch(url, json={"tags": ["b", "a"]}).json()
    assert same["version"] == body["version"]  # nothing changed: no new version
    cleared = api.http.patch(url, json={"notes": None, "tags": []}).json()
    assert (cleared["name"], cleared["tags"], cleared["notes"]) == ("renamed", [], None)
    assert api.http.get("/experiments", params={"q": "renamed"}).json()["total"] == 1


@pytest.mark.parametrize(
    "body, field",
    [
        ({"name": "x" * 201}, "name"),
        ({"name": "red \x1b[31m"}, "name"),
        ({"notes": "bell \x07"}, "notes"),
        ({"notes": "cr \r over"}, "notes"),
        ({"notes": "n" * 5001}, "notes"),
        ({"tags": ["with space"]}, "tags"),
        ({"tags": ["x" * 41]}, "tags"),
        ({"tags": [f"t{i}" for i in range(21)]}, "tags"),
        ({"tags": "one"}, "tags"),
        ({"spec": {}}, "spec"),
    ],
)
def test_patch_refuses_bad_fields_naming_them_and_keeps_the_row(api, body, field):
    created = submit(api, spec(name="kept")).json()
    r = api.http.patch(f"/experiments/{created['id']}", json=body)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"][:2] == ["body", field], r.text
    after = api.http.get(f"/experiments/{created['id']}").json()
    assert (after["name"], after["tags"], after["notes"], after["version"]) == ("kept", [], None, 1)


def test_patch_unknown_experiment_is_404(api):
    assert api.http.patch("/experiments/0123456789ab", json={"name": "x"}).status_code == 404


def test_compare_aligns_cells_and_differences_of_means(api):
    a = submit(api, spec(name="seed 7")).json()["id"]
    complete_all(api.store)
    b = submit(api, {**spec(name="seed 8", runs=3), "seed": 8}).json()["id"]
    complete_all(api.store)
    r = api.http.get("/compare", params={"ids": f"{a},{b}"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert [e["id"] for e in body["experiments"]] == [a, b]
    assert body["differences"] == ["name", "runs", "seed"]
    cells = plan(ExperimentSpec.model_validate(spec()))
    over = {(row["label"], row["metric"]): row for row in body["rows"] if row["over_groups"]}
    for cell in cells:  # each run's mean over targets 0 and 1: 10 c + 0.5 + i + r / 10
        for i, metric in enumerate(METRICS):
            row = over[(cell.label, metric)]
            assert row["group"] is None
            assert row["values"][0]["mean"] == pytest.approx(10.0 * cell.index + 0.5 + i + 0.05)
            assert row["values"][1]["mean"] == pytest.approx(10.0 * cell.index + 0.5 + i + 0.1)
            assert row["values"][1]["std"] == pytest.approx(0.1) and row["values"][1]["n"] == 3
            assert row["difference"][1] == pytest.approx(0.05)
    rows = {
        (row["label"], row["group"]["target"], row["metric"]): row for row in body["rows"] if not row["over_groups"]
    }
    assert len(rows) == len(cells) * 2 * len(METRICS)
    for cell in cells:
        for target in range(2):
            for i, metric in enumerate(METRICS):
                row = rows[(cell.label, target, metric)]
                base = 10.0 * cell.index + target + i
                mean_a = base + (0 + 1) / 2 / 10  # runs 0, 1
                mean_b = base + (0 + 1 + 2) / 3 / 10  # runs 0, 1, 2
                assert row["values"][0]["mean"] == pytest.approx(mean_a) and row["values"][0]["n"] == 2
                assert row["values"][1]["mean"] == pytest.approx(mean_b) and row["values"][1]["n"] == 3
                assert row["values"][1]["std"] == pytest.approx(0.1)
                assert row["difference"][0] == 0 and row["difference"][1] == pytest.approx(mean_b - mean_a)
                # other seeds: unpaired, Welch's interval and test (scipy's own as the reference), n = 2 warned
                test = row["tests"][1]
                assert row["tests"][0] is None and test["test"] == "Welch t interval and p" and not test["paired"]
                ref = sp_stats.ttest_ind(
                    [base + r / 10 for r in range(3)], [base + r / 10 for r in range(2)], equal_var=False
                )
                assert test["p"] == pytest.approx(ref.pvalue)
                assert test["ci95"] == pytest.approx(list(ref.confidence_interval(0.95)))
                assert test["n"] == 2 and "little power" in test["warning"]


def test_compare_pairs_the_runs_of_one_seed(api):
    """The same seed: run r of each shares its seeds and targets, so the runs pair by index (the common ones:
    the first experiment's 5 runs against the second's first 5 of 6)."""
    a = submit(api, spec(name="five", runs=5)).json()["id"]
    complete_all(api.store)
    b = submit(api, spec(name="six", runs=6)).json()["id"]
    complete_all(api.store)
    results = api.http.get(f"/experiments/{b}/results").json()
    assert results["rows"][0]["run_indices"] == list(range(6))
    body = api.http.get("/compare", params={"ids": f"{a},{b}"}).json()
    for row in body["rows"]:
        test = row["tests"][1]
        assert test["paired"] and test["test"] == "paired t interval, Wilcoxon signed-rank p"
        assert test["n"] == 5 and test["warning"] is None
        # fake_result's values depend on cell, target, run and metric only: every pair equal
        assert test["difference"] == 0 and test["ci95"] == [0, 0] and test["p"] == 1
        assert row["difference"][1] == pytest.approx(0.05)  # the means differ by run 5's value alone


def test_compare_of_other_protocols_keeps_each_ones_rows(api):
    a = submit(api, spec()).json()["id"]
    b = submit(api, spec(protocol="haea-convergence")).json()["id"]
    body = api.http.get("/compare", params={"ids": f"{a},{b}"}).json()
    assert "protocol" in body["differences"]
    assert body["rows"] == []  # nothing finished: no rows, no error


@pytest.mark.parametrize(
    "ids, status",
    [
        ("0123456789ab", 422),
        ("0123456789ab,0123456789ab", 422),
        ("abc,def", 422),
        ("", 422),
        (",".join(f"{i:012x}" for i in range(11)), 422),
    ],
)
def test_compare_refuses_bad_id_lists(api, ids, status):
    r = api.http.get("/compare", params={"ids": ids})
    assert r.status_code == status, r.text
    assert r.json()["detail"][0]["loc"] == ["query", "ids"]


def test_compare_names_an_unknown_experiment(api):
    a = submit(api, spec()).json()["id"]
    r = api.http.get("/compare", params={"ids": f"{a},0123456789ab"})
    assert r.status_code == 404 and "0123456789ab" in r.text


def test_estimate_plans_and_costs_without_storing(tmp_path, migrated_db, live_server):
    shutil.copy(migrated_db, tmp_path / "motionlearn.sqlite")
    with live_server(Settings(data_dir=tmp_path, max_runs_per_experiment=30, max_cells=10_000)) as api:
        _estimate(api)


def _estimate(api):
    body = {**spec(), "runs": 4}
    r = api.http.post("/experiments/estimate", json=body)
    assert r.status_code == 200, r.text
    est = r.json()
    expected = estimate(ExperimentSpec.model_validate(body))
    assert est["runs"] == expected.runs == len(plan(ExperimentSpec.model_validate(body))) * 4
    assert est["cpu_seconds"] == pytest.approx(expected.seconds_estimate)
    assert [c["label"] for c in est["cells"]] == [c.label for c in expected.cells]
    assert est["within_limits"] is True and est["problems"] == []
    assert api.http.get("/experiments").json()["total"] == 0  # nothing stored
    too_many = api.http.post("/experiments/estimate", json={**spec(), "runs": 6}).json()  # 36 runs > 30
    assert too_many["within_limits"] is False and too_many["runs"] == 6 * len(expected.cells)
    assert too_many["problems"][0]["loc"] == ["body", "runs"] and too_many["problems"][0]["field"] == "runs"
    assert too_many["problems"][0]["ctx"]["setting"] == "MOTIONLEARN_MAX_RUNS_PER_EXPERIMENT"
    refused = submit(api, {**spec(), "runs": 6})  # the same problems POST /experiments names
    assert refused.status_code == 422
    assert [p["msg"] for p in too_many["problems"]] == [p["msg"] for p in refused.json()["detail"]]
    grid = api.http.post(
        "/experiments/estimate",
        json={**spec(), "sweep": {"targets.count": list(range(1, 101)), "haea.population": list(range(2, 202))}},
    )
    assert grid.status_code == 200 and grid.json()["within_limits"] is False  # 20,000 cells > max_cells
    assert grid.json()["cells"] == [] and grid.json()["runs"] == 20_000 * 2  # not expanded
    assert grid.json()["problems"][0]["loc"] == ["body", "sweep"]
    for sweep, field in (
        ({"haea.population": [0] + list(range(2, 201)), "targets.count": list(range(1, 101))}, "sweep"),
        ({"haea.population": list(range(2, 202)), "targets.count": list(range(1, 101))}, "protocol"),
    ):
        body = {**spec(), "sweep": sweep, **({"protocol": "no-such"} if field == "protocol" else {})}
        r = api.http.post("/experiments/estimate", json=body)  # a bad value in a huge grid: still a 422
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][1] == field, r.text
    bad = api.http.post("/experiments/estimate", json={**spec(), "set": {"robot.joint": 2}})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"][:2] == ["body", "set"]


def _info(**fields) -> ExperimentInfo:
    base = submit_time = fields.pop("base")
    return ExperimentInfo(
        id="0123456789ab",
        spec=ExperimentSpec.model_construct(protocol=PROTOCOL, runs=4, seed=0),
        created_at=submit_time,
        updated_at=base + timedelta(seconds=fields.pop("elapsed")),
        finished_at=None,
        progress={},
        version=3,
        started_at=base,
        **fields,
    )


def test_work_fraction_counts_targets_and_the_eta_follows_the_pace(tmp_path):
    from datetime import datetime, timezone

    t0 = datetime(2026, 12, 1, tzinfo=timezone.utc)
    # 4 runs: 1 done, 2 running at 1/2 and 1/4 of their targets: 1.75 runs of 4 in 70 s -> 160 s in all.
    info = _info(
        base=t0,
        elapsed=70,
        status="running",
        runs_total=4,
        runs_done=1,
        runs_succeeded=1,
        runs_failed=0,
        runs_running=2,
        running_fraction=0.75,
        runs_queued=1,
    )
    out = experiment_out(info, "http://x")
    assert out.progress.work_fraction == pytest.approx(1.75 / 4) and out.progress.fraction == 0.25
    assert out.progress.eta == t0 + timedelta(seconds=160)
    done = experiment_out(
        _info(
            base=t0,
            elapsed=70,
            status="cancelled",
            runs_total=4,
            runs_done=4,
            runs_succeeded=0,
            runs_failed=0,
            runs_running=0,
            runs_cancelled=4,
        ),
        "http://x",
    )
    assert done.progress.eta is None


def test_the_store_sums_running_runs_target_shares(tmp_path):
    from services.store.sqlalchemy_store import SqlAlchemyStore

    url = f"sqlite:///{tmp_path / 'db.sqlite'}"
    migrate.upgrade(url)
    store = SqlAlchemyStore(url)
    try:
        info, _ = store.create_experiment(ExperimentSpec.model_validate(spec(runs=3)), 1)
        first, second = store.claim_run("w", 30), store.claim_run("w", 30)
        store.heartbeat(first, 30, {"done": 1, "total": 9, "targets_done": 3, "targets_total": 12})
        store.heartbeat(second, 30, {"done": 2, "total": 8})  # no targets: the protocol's own count
        got = store.get_experiment(info.id)
        assert got.running_fraction == pytest.approx(3 / 12 + 2 / 8)
        assert got.started_at is not None and got.started_at.tzinfo is not None
        assert got.started_at <= got.updated_at
    finally:
        store.close()


def test_migration_0002_keeps_existing_experiments(tmp_path):
    """A database at 0001 with an experiment: upgraded, the experiment reads back with no tags and no notes."""
    from alembic import command

    from services.store.sqlalchemy_store import SqlAlchemyStore

    path = tmp_path / "old.sqlite"
    url = f"sqlite:///{path}"
    with migrate.migration_connection(url) as conn:
        cfg = migrate.alembic_config(url)
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "0001")
    with sqlite3.connect(path) as raw:
        raw.execute(
            "INSERT INTO experiments (id, name, protocol, spec, cells, status, version, created_at, "
            "updated_at) VALUES ('0123456789ab', 'old one', 'haea-grid', "
            '\'{"protocol": "haea-grid", "runs": 1, "seed": 0, "set": {}, "sweep": {}, '
            "\"name\": \"old one\"}', 1, 'queued', 1, '2026-12-01 00:00:00', '2026-12-01 00:00:00')"
        )
    assert migrate.upgrade(url) == migrate.head_revision()
    store = SqlAlchemyStore(url)
    try:
        old = store.get_experiment("0123456789ab")
        assert (old.name, old.tags, old.notes) == ("old one", (), None)
        assert store.list_experiments(tag="x")[1] == 0 and store.list_experiments(query="old")[1] == 1
        tagged = store.update_experiment("0123456789ab", tags=["x"])
        assert tagged.tags == ("x",) and tagged.version == 2
    finally:
        store.close()


def test_other_targets_line_up_over_the_cells_groups_only():
    """Two summaries whose targets differ (another seed draws other targets): the per-target rows stay apart,
    the rows over each cell's targets line up (per run: the mean over its targets; then over runs)."""
    from motionlearn.report.compare import align

    def summary(targets, runs):
        return {
            "metrics": ["d"],
            "rows": [
                {
                    "label": "P=10",
                    "group": {"target": i, "x": x},
                    "metrics": {"d": {"mean": 0, "std": 0, "n": len(v), "values": v}},
                }
                for i, (x, v) in enumerate(zip(targets, runs))
            ],
        }

    a = summary([1.0, 2.0], [[1.0, 3.0], [5.0, 7.0]])  # run 0: (1 + 5) / 2 = 3, run 1: (3 + 7) / 2 = 5
    b = summary([8.0, 9.0], [[2.0, 2.0], [4.0, 4.0]])  # runs 3 and 3
    rows = align([a, b])
    over = [r for r in rows if r["over_groups"]]
    assert len(over) == 1 and over[0]["values"][0] == {"mean": 4.0, "std": pytest.approx(2**0.5), "n": 2}
    assert over[0]["values"][1] == {"mean": 3.0, "std": 0.0, "n": 2} and over[0]["difference"] == [0.0, -1.0]
    per_target = [r for r in rows if not r["over_groups"]]
    assert len(per_target) == 4 and all(sum(v is not None for v in r["values"]) == 1 for r in per_target)
