"""`motionlearn import REPORT_DIR`: the committed faithful study into a data dir (a real SQLite file) and into a
running service (a real uvicorn), seen by `list`, `results` and `compare`; its tables equal to the report's
own, read here from results.json; importing twice adds nothing; existing rows untouched; bad folders refused
with one line and exit 2 (issue 27 item 4)."""

from __future__ import annotations

import json
import math
import shutil
import sqlite3
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from services.cli.main import register
from services.settings import Settings

ROOT = Path(__file__).resolve().parents[3]
FAITHFUL = ROOT / "reports" / "2026-12-24-faithful"
ABLATION = ROOT / "reports" / "2026-12-24-ablation"
TAG = "report:2026-12-24-faithful"
TOKEN = "import-test-token-77"

APP = typer.Typer()
register(APP)


def cli(*args: str):
    return CliRunner().invoke(APP, list(args), env={"COLUMNS": "250"})


def report() -> dict:
    return json.loads((FAITHFUL / "results.json").read_text())


def counts(db: Path) -> tuple[int, int, int]:
    with sqlite3.connect(db) as c:
        return tuple(
            c.execute(f"SELECT count(*) FROM {t}").fetchone()[0] for t in ("experiments", "runs", "run_results")
        )


def same_number(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12)


def assert_table_is_the_reports(results: dict, doc: dict) -> None:
    """The API's summary rows against the report's rows: cells, labels, params, groups, runs, every metric's
    per-run values exactly and mean / std / n."""
    rows = results["rows"]
    assert len(rows) == len(doc["rows"]), doc["spec"]["protocol"]
    for ours, theirs in zip(rows, doc["rows"]):
        for key in ("cell", "label", "params", "group", "runs"):
            assert ours[key] == theirs[key], (doc["spec"]["protocol"], key)
        assert set(ours["metrics"]) == set(theirs["metrics"]), doc["spec"]["protocol"]
        for name, stat in theirs["metrics"].items():
            got = ours["metrics"][name]
            assert got["values"] == stat["values"], (doc["spec"]["protocol"], name)
            assert got["n"] == stat["n"]
            assert same_number(got["mean"], stat["mean"]) and same_number(got["std"], stat["std"])


@pytest.fixture
def data_dir(tmp_path):
    folder = tmp_path / "data"
    first = cli("import", str(FAITHFUL), "--data-dir", str(folder))
    assert first.exit_code == 0, first.output
    return folder


def test_faithful_study_in_a_data_dir_is_listed_with_the_reports_tables(data_dir, live_server):
    doc = report()
    ids = {name: p["experiment_id"] for name, p in doc["protocols"].items()}
    with live_server(Settings(data_dir=data_dir)) as api:
        listed = cli("list", "--tag", TAG, "--json", "--limit", "50", "--server", api.url)
        assert listed.exit_code == 0, listed.output
        items = json.loads(listed.stdout)["items"]
        assert sorted(i["id"] for i in items) == sorted(ids.values())  # the report's own ids, all nine
        for item in items:
            assert item["status"] == "succeeded" and "imported" in item["tags"]
            assert item["name"].endswith("[2026-12-24-faithful]")
        for name, experiment_id in ids.items():
            results = api.http.get(f"/experiments/{experiment_id}/results").json()
            assert results["protocol"] == name and results["complete"] is True
            assert_table_is_the_reports(results, doc["protocols"][name])
            runs = api.http.get(f"/experiments/{experiment_id}/runs", params={"limit": 1000}).json()["items"]
            assert len(runs) == doc["protocols"][name]["runs_succeeded"]
            assert {r["status"] for r in runs} == {"succeeded"}
        # one run's metrics are the report's i-th values; its wall time the report's run_seconds
        seeded = doc["protocols"]["nn-seeded"]
        run = api.http.get(f"/runs/{ids['nn-seeded']}-c1-r7").json()
        assert run["metrics"]["DT_m"] == seeded["rows"][1]["metrics"]["DT_m"]["values"][7]
        assert run["wall_seconds"] == seeded["run_seconds"][1]["values"][7]
        # the old T_mmax reading is in the stored spec and said in the notes; step-response never reads it
        experiment = api.http.get(f"/experiments/{ids['nn-seeded']}").json()
        assert experiment["spec"]["set"] == {"fitness.t_mmax": "joint-limit"}
        assert 'fitness.t_mmax="joint-limit"' in experiment["notes"] and "results.json" in experiment["notes"]
        assert api.http.get(f"/experiments/{ids['step-response']}").json()["spec"]["set"] == {}
        # results and compare on imported experiments, from the CLI
        shown = cli("results", ids["nn-dependent"], "--server", api.url)
        assert shown.exit_code == 0, shown.output
        assert "DT_m" in shown.stdout
        compared = cli("compare", ids["nn-independent"], ids["nn-dependent"], "--json", "--server", api.url)
        assert compared.exit_code == 0, compared.output
        body = json.loads(compared.stdout)
        assert "protocol" in body["differences"] and [e["id"] for e in body["experiments"]] == [
            ids["nn-independent"],
            ids["nn-dependent"],
        ]


def test_importing_twice_adds_nothing_and_existing_rows_stay(data_dir):
    db = data_dir / "motionlearn.sqlite"
    before = counts(db)
    assert before[0] == 9 and before[1] == before[2] == sum(p["runs_succeeded"] for p in report()["protocols"].values())
    with sqlite3.connect(db) as c:
        rows = c.execute("SELECT * FROM experiments ORDER BY id").fetchall()
    again = cli("import", str(FAITHFUL), "--data-dir", str(data_dir))
    assert again.exit_code == 0, again.output
    assert again.stdout.count("already there") == 9 and "0 experiment(s) imported" in again.output
    assert counts(db) == before
    with sqlite3.connect(db) as c:
        assert c.execute("SELECT * FROM experiments ORDER BY id").fetchall() == rows


def test_a_taken_id_gets_a_new_one_and_the_owner_of_the_id_is_untouched(tmp_path, migrated_db):
    from motionlearn.core.spec import ExperimentSpec
    from services.store import open_store

    folder = tmp_path / "data"
    folder.mkdir()
    shutil.copy(migrated_db, folder / "motionlearn.sqlite")
    taken = report()["protocols"]["haea-convergence"]["experiment_id"]
    store = open_store(f"sqlite:///{folder / 'motionlearn.sqlite'}")
    mine, _ = store.create_experiment(ExperimentSpec(protocol="haea-convergence", runs=2), 1)
    store.close()
    with sqlite3.connect(folder / "motionlearn.sqlite") as c:  # an experiment of this service with that id
        c.execute("UPDATE runs SET experiment_id = ? WHERE experiment_id = ?", (taken, mine.id))
        c.execute("UPDATE experiments SET id = ? WHERE id = ?", (taken, mine.id))
        before = c.execute("SELECT * FROM experiments").fetchall()
    result = cli("import", str(FAITHFUL), "--data-dir", str(folder))
    assert result.exit_code == 0, result.output
    line = next(x for x in result.stdout.splitlines() if x.startswith("haea-convergence\t"))
    assert line.split("\t")[1] != taken
    with sqlite3.connect(folder / "motionlearn.sqlite") as c:
        assert c.execute("SELECT * FROM experiments WHERE id = ?", (taken,)).fetchall() == before
        assert c.execute("SELECT count(*) FROM experiments").fetchone()[0] == 10


def test_import_through_the_api_needs_the_token_and_is_idempotent(tmp_path, migrated_db, live_server):
    shutil.copy(migrated_db, tmp_path / "motionlearn.sqlite")
    with live_server(Settings(data_dir=tmp_path, api_token=TOKEN)) as api:
        refused = cli("import", str(FAITHFUL), "--server", api.url)
        assert refused.exit_code == 1 and "error:" in refused.output and "Traceback" not in refused.output
        assert counts(tmp_path / "motionlearn.sqlite")[0] == 0
        first = cli("import", str(FAITHFUL), "--server", api.url, "--token", TOKEN)
        assert first.exit_code == 0, first.output
        assert first.stdout.count("\timported") == 9
        after = counts(tmp_path / "motionlearn.sqlite")
        second = cli("import", str(FAITHFUL), "--server", api.url, "--token", TOKEN)
        assert second.exit_code == 0 and second.stdout.count("already there") == 9
        assert counts(tmp_path / "motionlearn.sqlite") == after
        doc = report()["protocols"]["nn-capacity"]
        results = api.http.get(f"/experiments/{doc['experiment_id']}/results").json()
        assert_table_is_the_reports(results, doc)
        # the same document once more, straight: 200 and the same experiment
        from services.api.importing import report_documents

        body = next(d for d in report_documents(FAITHFUL) if d.entry == "nn-capacity").model_dump(mode="json")
        again = api.http.post("/experiments/import", json=body, headers={"Authorization": f"Bearer {TOKEN}"})
        assert again.status_code == 200 and again.json()["created"] is False
        assert again.json()["id"] == doc["experiment_id"]
        # /experiments/import is an operation, not an experiment's id: another method is a 405 naming POST
        for method in ("GET", "PATCH"):
            other = api.http.request(
                method, "/experiments/import", json={}, headers={"Authorization": f"Bearer {TOKEN}"}
            )
            assert other.status_code == 405 and other.headers["allow"] == "POST, OPTIONS", (method, other.text)
        # a document this installation cannot take: 422 naming the field, nothing written
        body["spec"]["protocol"] = "no-such-protocol"
        bad = api.http.post("/experiments/import", json=body, headers={"Authorization": f"Bearer {TOKEN}"})
        assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "spec", "protocol"]
        # a grid over the service's limit: named where it sits in an import's body, spec.sweep
        body["spec"]["protocol"] = "nn-capacity"
        body["spec"]["sweep"] = {"haea.population": list(range(2, 120)), "haea.generations": list(range(1, 120))}
        big = api.http.post("/experiments/import", json=body, headers={"Authorization": f"Bearer {TOKEN}"})
        assert big.status_code == 422 and big.json()["detail"][0]["loc"] == ["body", "spec", "sweep"], big.text
        assert big.json()["detail"][0]["type"] == "limit_exceeded"
        assert counts(tmp_path / "motionlearn.sqlite") == after


def test_the_ablation_ledger_imports_each_run(tmp_path):
    result = cli("import", str(ABLATION), "--data-dir", str(tmp_path / "data"))
    assert result.exit_code == 0, result.output
    ledger = json.loads((ABLATION / "finished.json").read_text())["experiments"]
    assert result.stdout.count("\timported") == len(ledger)
    with sqlite3.connect(tmp_path / "data" / "motionlearn.sqlite") as c:
        first = ledger[0]
        row = c.execute(
            "SELECT r.metrics FROM run_results r JOIN runs u ON u.id = r.run_id "
            "WHERE u.experiment_id = ? AND u.cell_index = 0 AND u.run_index = 3",
            (first["experiment_id"],),
        ).fetchone()
        assert json.loads(row[0]) == next(r["metrics"] for r in first["runs"] if r["run"] == 3)


def _broken(tmp_path: Path, edit) -> Path:
    folder = tmp_path / "broken-report"
    folder.mkdir(exist_ok=True)
    doc = report()
    edit(doc)
    (folder / "results.json").write_text(json.dumps(doc))
    return folder


@pytest.mark.parametrize(
    "case, words",
    [
        ("missing", "not a folder"),
        ("empty", "not a report folder"),
        ("corrupt", "results.json: not JSON"),
        ("format", "results.json: format"),
        ("protocol", "spec.protocol: 'nn-gone' is not a protocol of this installation"),
        ("cells", "cells: the report's cells"),
        ("values", "rows[2].metrics.DT_m.values: needs one value per run (30), got 29"),
        ("text", "protocols.nn-seeded.rows.0.metrics.DT_m.values.3"),
    ],
)
def test_bad_folders_are_refused_in_one_line_and_nothing_is_written(tmp_path, case, words):
    if case == "missing":
        folder = tmp_path / "nowhere"
    elif case == "empty":
        folder = tmp_path / "empty"
        folder.mkdir()
    elif case == "corrupt":
        folder = tmp_path / "corrupt"
        folder.mkdir()
        (folder / "results.json").write_text(report_text := (FAITHFUL / "results.json").read_text()[:5000])
        assert report_text
    else:

        def edit(doc):
            seeded = doc["protocols"]["nn-seeded"]
            if case == "format":
                doc["format"] = "motionlearn.reproduce/0"
            elif case == "protocol":
                seeded["spec"]["protocol"] = "nn-gone"
            elif case == "cells":
                seeded["cells"][1]["params"]["robot.joints"] = 5
            elif case == "values":
                seeded["rows"][2]["metrics"]["DT_m"]["values"].pop()
            elif case == "text":
                seeded["rows"][0]["metrics"]["DT_m"]["values"][3] = "twelve"

        folder = _broken(tmp_path, edit)
    result = cli("import", str(folder), "--data-dir", str(tmp_path / "data"))
    assert result.exit_code == 2, result.output
    assert result.output.startswith("error: ") and len(result.output.strip().splitlines()) == 1, result.output
    assert words in result.output and "Traceback" not in result.output
    assert not (tmp_path / "data").exists()  # checked before anything is written: not even the file


def test_a_data_dir_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "data").write_text("not a folder")
    result = cli("import", str(FAITHFUL), "--data-dir", str(tmp_path / "data"))
    assert result.exit_code == 2 and "a file, not a folder" in result.output
