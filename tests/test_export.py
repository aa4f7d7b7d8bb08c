"""Runs in long form (GET /experiments/{id}/export.csv, GET /export.csv, `motionlearn export`) against a real
uvicorn server and SQLite file. The runs are completed with tests/test_api.py's known numbers (metric m of
target t in cell c, run r = 10 c + t + r / 10 + index of m; over the whole run c + r), so every line is
checked against values written by hand."""

from __future__ import annotations

import csv
import io

import pytest

from motionlearn.experiment import plan
from motionlearn.spec import ExperimentSpec
from tests.test_api import CELLS, METRICS, PROTOCOL, complete_all, spec, submit
from tests.test_cli_analysis import cli


@pytest.fixture
def api(fresh_api):
    return fresh_api


def _rows(text: str, crlf: bool = True) -> list[dict[str, str]]:
    assert text.startswith("experiment,protocol,cell,label,run,run_id,seed,")
    assert "\r\n" in text or not crlf   # RFC 4180 line ends (a terminal's capture may turn them into \n)
    return list(csv.DictReader(io.StringIO(text)))


def test_one_experiment_in_long_form(api):
    a = submit(api, spec(runs=2, set={"haea.generations": 5})).json()["id"]
    run_ids = set(complete_all(api.store))
    r = api.http.get(f"/experiments/{a}/export.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert f'filename="{a}-runs.csv"' in r.headers["content-disposition"]
    rows = _rows(r.text)
    cells = plan(ExperimentSpec.model_validate(spec(runs=2, set={"haea.generations": 5})))
    header = list(rows[0])
    assert header[7] == "group.target"   # fake_result's groups have one key
    params = [k for k in header if k.startswith("param.")]
    varied = sorted({f"param.{k}" for c in cells for k in c.overrides} | {"param.haea.generations"})
    assert params == varied
    assert header[-2:] == ["metric", "value"]
    seen = set()
    for row in rows:
        c, run = int(row["cell"]), int(row["run"])
        assert row["experiment"] == a and row["protocol"] == PROTOCOL and row["seed"] == "7"
        assert row["label"] == cells[c].label and row["run_id"] in run_ids
        assert row["param.haea.generations"] == "5"
        for key, value in cells[c].overrides.items():
            assert row[f"param.{key}"] == str(value)
        if row["metric"] not in METRICS:
            continue   # a metric the protocol derives from its records (Protocol.complete): not fake_result's
        i = METRICS.index(row["metric"])
        if row["group.target"] == "":
            assert float(row["value"]) == pytest.approx(c + run)          # over the whole run
        else:
            t = int(row["group.target"])
            assert float(row["value"]) == pytest.approx(10 * c + t + run / 10 + i)
        seen.add((c, run, row["group.target"], row["metric"]))
    # every run, both targets and the whole run, every metric: nothing left out
    assert len(seen) == CELLS * 2 * 3 * len(METRICS)
    assert len({row["run_id"] for row in rows}) == CELLS * 2 == len(run_ids)


def test_several_experiments_and_the_cli(api, tmp_path):
    a = submit(api, spec(runs=1)).json()["id"]
    b = submit(api, spec(runs=1, seed=8, set={"fitness.alpha": 0.8})).json()["id"]
    complete_all(api.store)
    rows = _rows(api.http.get("/export.csv", params={"ids": f"{a},{b}"}).text)
    assert {row["experiment"] for row in rows} == {a, b}
    # the union of the parameters: empty where an experiment leaves a field at its default
    assert {row["param.fitness.alpha"] for row in rows if row["experiment"] == a} == {""}
    assert {row["param.fitness.alpha"] for row in rows if row["experiment"] == b} == {"0.8"}
    assert {row["seed"] for row in rows if row["experiment"] == b} == {"8"}
    out = tmp_path / "runs.csv"
    done = cli(api, "export", a, b, "--out", str(out))
    assert done.exit_code == 0, done.output
    assert out.read_bytes().decode("utf-8") == api.http.get("/export.csv", params={"ids": f"{a},{b}"}).text
    assert f"{len(rows)} lines" in done.stderr
    shown = cli(api, "export", a)
    assert shown.exit_code == 0 and _rows(shown.stdout, crlf=False)[0]["experiment"] == a


@pytest.mark.parametrize("ids, status", [("", 422), ("abc", 422), ("0123456789ab,0123456789ab", 422),
                                         ("0123456789ab", 404)])
def test_bad_id_lists(api, ids, status):
    r = api.http.get("/export.csv", params={"ids": ids})
    assert r.status_code == status, r.text


def test_cli_refuses_bad_paths_before_any_request(api, tmp_path):
    for out, word in ((tmp_path, "a folder"), (tmp_path / "no" / "such.csv", "does not exist")):
        result = cli(api, "export", "0123456789ab", "--out", str(out))
        assert result.exit_code == 2 and word in result.stderr and "Traceback" not in result.output
