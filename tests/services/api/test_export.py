"""Runs in long form (GET /experiments/{id}/export.csv, GET /export.csv, `motionlearn export`) against a real
uvicorn server and SQLite file. The runs are completed with tests/services/api/test_api.py's known numbers (metric m of
target t in cell c, run r = 10 c + t + r / 10 + index of m; over the whole run c + r), so every line is
checked against values written by hand."""

from __future__ import annotations

import csv
import io
from types import SimpleNamespace
from xml.etree import ElementTree

import pytest

from motionlearn.study.experiment import plan
from motionlearn.core.spec import ExperimentSpec
from tests.services.api.test_api import CELLS, METRICS, PROTOCOL, complete_all, spec, submit
from tests.services.cli.test_cli_analysis import cli


@pytest.fixture
def api(fresh_api):
    return fresh_api


def _rows(text: str, crlf: bool = True) -> list[dict[str, str]]:
    assert text.startswith("experiment,protocol,cell,label,run,run_id,seed,")
    assert "\r\n" in text or not crlf  # RFC 4180 line ends (a terminal's capture may turn them into \n)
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
    assert header[7] == "group.target"  # fake_result's groups have one key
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
            continue  # a metric the protocol derives from its records (Protocol.complete): not fake_result's
        i = METRICS.index(row["metric"])
        if row["group.target"] == "":
            assert float(row["value"]) == pytest.approx(c + run)  # over the whole run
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


@pytest.mark.parametrize(
    "ids, status", [("", 422), ("abc", 422), ("0123456789ab,0123456789ab", 422), ("0123456789ab", 404)]
)
def test_bad_id_lists(api, ids, status):
    r = api.http.get("/export.csv", params={"ids": ids})
    assert r.status_code == status, r.text


def test_cli_refuses_bad_paths_before_any_request(api, tmp_path):
    for out, word in ((tmp_path, "a folder"), (tmp_path / "no" / "such.csv", "does not exist")):
        result = cli(api, "export", "0123456789ab", "--out", str(out))
        assert result.exit_code == 2 and word in result.stderr and "Traceback" not in result.output


# ------------------------------------------------------------------ a metric against a parameter (GET /across)


def test_across_by_hand():
    """motionlearn.report.across on lines written by hand: whole-run lines used as they are, a per-group-only metric
    as each run's mean over its groups, unset values as 'default', numbers in numeric order."""
    from motionlearn.report.across import AcrossError, across

    header = [
        "experiment",
        "protocol",
        "cell",
        "label",
        "run",
        "run_id",
        "seed",
        "group.target",
        "param.a",
        "metric",
        "value",
    ]
    lines = [
        ["e1", "p", "0", "a=10", "0", "", "0", "", "10", "d", "4.0"],
        ["e1", "p", "0", "a=10", "1", "", "0", "", "10", "d", "6.0"],
        ["e1", "p", "1", "a=2", "0", "", "0", "", "2", "d", "nan"],  # a run that reached no number
        ["e2", "p", "0", "", "0", "", "0", "", "", "d", "7.0"],
        ["e2", "p", "0", "", "0", "", "0", "0", "", "g", "1.0"],  # g only per target: the run's mean, 2
        ["e2", "p", "0", "", "0", "", "0", "1", "", "g", "3.0"],
    ]
    result = across(header, lines, "param.a", "d")
    assert [v["x"] for v in result["values"]] == ["2", "10", "default"] and not result["numeric"]
    ten = result["values"][1]
    assert ten["n"] == 2 and ten["mean"] == 5.0 and ten["std"] == pytest.approx(2**0.5)
    half = 12.706204736174707 * 2**0.5 / 2**0.5  # t(0.975, 1) x std / sqrt(n)
    assert ten["ci95"] == pytest.approx([5.0 - half, 5.0 + half])
    assert result["values"][0] == {"x": "2", "n": 0, "mean": None, "std": None, "ci95": None}
    assert across(header, lines, "param.a", "d", default_value="0")["values"][0]["x"] == "0"
    assert across(header, lines, "param.a", "d", default_value="0")["numeric"]
    g = across(header, lines, "param.a", "g")
    assert [(v["x"], v["mean"]) for v in g["values"]] == [("default", 2.0)]
    for x, metric, field in (("param.b", "d", "x"), ("param.a", "nothing", "metric")):
        with pytest.raises(AcrossError) as caught:
            across(header, lines, x, metric)
        assert caught.value.field == field and field in str(caught.value)


def test_across_experiments_through_the_api_and_the_cli(api, tmp_path):
    import numpy as np
    from scipy import stats as sp

    a = submit(api, spec(runs=2)).json()["id"]
    b = submit(api, spec(runs=3, set={"fitness.alpha": 0.8})).json()["id"]
    complete_all(api.store)
    r = api.http.get("/across", params={"ids": f"{a},{b}", "x": "param.fitness.alpha", "metric": METRICS[0]})
    assert r.status_code == 200, r.text
    body = r.json()
    assert [v["x"] for v in body["values"]] == ["0.8", "default"]
    # fake_result: a metric over the whole run is cell + run
    for v, runs in zip(body["values"], (3, 2)):
        sample = np.array([c + run for c in range(CELLS) for run in range(runs)], dtype=float)
        half = sp.t.ppf(0.975, sample.size - 1) * sample.std(ddof=1) / np.sqrt(sample.size)
        assert v["n"] == sample.size and v["mean"] == pytest.approx(sample.mean())
        assert v["ci95"] == pytest.approx([sample.mean() - half, sample.mean() + half])
    assert len(body["points"]) == CELLS * 5
    by_population = api.http.get(
        "/across", params={"ids": a, "x": "param.haea.population", "metric": METRICS[0]}
    ).json()
    assert by_population["numeric"] and [float(v["x"]) for v in by_population["values"]] == [5.0, 10.0, 15.0]
    bad = api.http.get("/across", params={"ids": a, "x": "param.nothing", "metric": METRICS[0]})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "x"]
    bad = api.http.get("/across", params={"ids": a, "x": "seed", "metric": "no_such_metric"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "metric"]

    out = tmp_path / "alpha.png"
    done = cli(api, "plot", a, b, "--x", "param.fitness.alpha", "--metric", METRICS[0], "--out", str(out))
    assert done.exit_code == 0, done.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"{CELLS * 5} runs" in done.stderr
    table = cli(api, "plot", a, b, "--x", "param.fitness.alpha", "--metric", METRICS[0])
    assert table.exit_code == 0 and "0.8" in table.stdout and "95 % interval" in table.stdout
    vector = tmp_path / "alpha.svg"  # the suffix picks the format: an SVG drawing, its texts as <text>
    done = cli(api, "plot", a, b, "--x", "param.fitness.alpha", "--metric", METRICS[0], "--out", str(vector))
    assert done.exit_code == 0, done.output
    assert vector.read_text(encoding="utf-8").lstrip().startswith("<?xml") and "<svg" in vector.read_text()
    root = ElementTree.parse(vector).getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    assert root.findall(".//{http://www.w3.org/2000/svg}path"), "no paths: not a vector drawing"
    assert not root.findall(".//{http://www.w3.org/2000/svg}image"), "a raster image inside the SVG"
    nowhere = SimpleNamespace(url="http://127.0.0.1:9")  # no server there: a request would fail otherwise
    for args, words in (
        (["--out", str(tmp_path / "x.gif")], ("--out", "*.png or *.svg")),
        (["--out", str(tmp_path)], ("--out", "a folder")),
    ):
        refused = cli(nowhere, "plot", a, "--x", "seed", "--metric", METRICS[0], *args)  # before any request
        assert refused.exit_code == 2 and all(w in refused.stderr for w in words), refused.stderr
    assert not (tmp_path / "x.gif").exists()
    unknown = cli(api, "plot", a, "--x", "param.nothing", "--metric", METRICS[0])
    assert unknown.exit_code != 0 and "param.nothing" in unknown.output and "Traceback" not in unknown.output
