"""``motionlearn reproduce``: the whole source study in one command (services/studies/reproduce.py, motionlearn/report/study_report.py).

The smoke test runs every protocol at reduced sizes (2 runs, few targets, iterations and generations)
through one real embedded service (``motionlearn serve`` in a subprocess: uvicorn, the queue worker, a
local Ray, SQLite in a temporary folder), checks REPORT.md, its PNGs and results.json, then runs the same
command again: the experiments are reused (no new ids, nothing recomputed) and it finishes fast.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import httpx
import pytest
from typer.testing import CliRunner

from services.cli.main import app
from motionlearn.study.protocols import PROTOCOLS as _ALL_PROTOCOLS

from motionlearn.core.results import RunResult
from motionlearn.report.assumptions import ASSUMPTIONS
from motionlearn.report.study_report import carried_entries, make_entry, markdown_table, results_document, write_report
from motionlearn.core.spec import ExperimentSpec
from motionlearn.core.paths import parse_set_args
from services.studies import reproduce as rep
from services.studies.driver import idempotency_key
from services.serve_process import serve_process

# The source's study (MODEL.md section 5), in its table's order. Other modules of the suite register
# "_test-*" plug-in protocols in the same process; they are not part of the study.
SOURCE_STUDY = [
    "step-response",
    "pareto-front",
    "haea-convergence",
    "haea-grid",
    "haea-robots",
    "nn-capacity",
    "nn-independent",
    "nn-dependent",
    "nn-seeded",
]
PROTOCOLS = {name: _ALL_PROTOCOLS[name] for name in SOURCE_STUDY}
TOKEN = "reproduce-token"
ROOT = Path(__file__).resolve().parents[3]
SMOKE = [
    "network.max_iterations=50",
    "training.size=4",
    "training.test_targets=10",
    "targets.count=3",
    "haea.generations=5",
]
PNG = b"\x89PNG\r\n\x1a\n"


def invoke(*args: str):
    return CliRunner().invoke(app, ["reproduce", *args], env={"COLUMNS": "200"})


# ------------------------------------------------------------------ without a service


def test_idempotency_key_is_the_canonical_spec_hash():
    a = ExperimentSpec(protocol="haea-grid", runs=2, seed=1, set={"haea.generations": 5, "targets.count": 3})
    b = ExperimentSpec(protocol="haea-grid", runs=2, seed=1, set={"targets.count": 3, "haea.generations": 5})
    c = ExperimentSpec(protocol="haea-grid", runs=3, seed=1, set={"targets.count": 3, "haea.generations": 5})
    assert idempotency_key(a) == idempotency_key(b) != idempotency_key(c)
    assert re.fullmatch(r"reproduce-[0-9a-f]{64}", idempotency_key(a))
    assert idempotency_key(a, 2).endswith("-retry2")


def test_protocols_in_model_order_deterministic_ones_once():
    assert rep.selected_protocols([]) == list(PROTOCOLS)
    assert rep.selected_protocols(["nn-seeded,step-response"]) == ["step-response", "nn-seeded"]
    with pytest.raises(rep.StudyError, match="unknown protocol"):
        rep.selected_protocols(["no-such"])
    specs = rep.study_specs(list(PROTOCOLS), 7, 3, {"haea.generations": 5})
    assert [s.protocol for s in specs] == list(PROTOCOLS)
    assert {s.protocol: s.runs for s in specs} == {n: 1 if p.deterministic else 7 for n, p in PROTOCOLS.items()}
    assert all(s.seed == 3 and s.set == {"haea.generations": 5} for s in specs)
    assert rep.split_extra(["pareto-front", "a.b=1", "x"]) == (["pareto-front", "x"], ["a.b=1"])


def test_bad_override_fails_before_anything_starts(tmp_path):
    result = invoke("--set", "robot.joints=99", "--out", str(tmp_path / "o"), "--server", "http://127.0.0.1:9")
    assert result.exit_code == 2, result.output
    assert "robot.joints" in result.output
    assert not (tmp_path / "o").exists()


def test_report_json_is_strict_and_tables_markdown(tmp_path):
    spec = ExperimentSpec(protocol="haea-convergence", runs=2, seed=0)
    results = {
        (0, r): RunResult(metrics={"best_fitness": -0.1 * (r + 1), "distance": math.nan, "final_mean": -0.3})
        for r in range(2)
    }
    entry = make_entry(spec, results, experiment_id="e1", wall_seconds=1.5, run_seconds={(0, 0): 0.5, (0, 1): 0.7})
    table = markdown_table(entry.summary)
    assert table.splitlines()[0].startswith("| cell | parameters | runs | best_fitness")
    assert "-0.1500 ± 0.0707" in table
    doc = results_document([entry], {"cores": 2}, {"runs": 2})
    text = json.dumps(doc, allow_nan=False)  # NaN became null
    row = json.loads(text)["protocols"]["haea-convergence"]["rows"][0]
    assert row["metrics"]["best_fitness"]["values"] == [-0.1, -0.2]
    assert row["metrics"].get("distance", {"mean": None})["mean"] is None
    assert len(doc["assumptions"]) == len(ASSUMPTIONS)
    report, _ = write_report([entry], tmp_path, {"runs": 2, "seed": 0}, {"cores": 2, "packages": {}}, figures=False)
    assert "## haea-convergence" in report.read_text()


# ------------------------------------------------------------------ through a real service


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    folder = tmp_path_factory.mktemp("reproduce-serve")
    env = {"MOTIONLEARN_HEARTBEAT_SECONDS": "0.5", "MOTIONLEARN_POLL_SECONDS": "0.1"}
    with serve_process(folder, token=TOKEN, env=env) as server:
        with httpx.Client(base_url=server.url, timeout=60, headers={"Authorization": f"Bearer {TOKEN}"}) as http:
            yield SimpleNamespace(url=server.url, http=http, log=server.log)


def test_whole_study_then_resume(service, tmp_path):
    out = tmp_path / "study"
    args = ["--runs", "2", "--server", service.url, "--token", TOKEN, "--out", str(out), "--set", *SMOKE]

    # an earlier, interrupted invocation had already submitted haea-robots: it is found again, not recomputed
    early_spec = rep.study_specs(["haea-robots"], 2, 0, parse_set_args(SMOKE))[0]
    early = service.http.post(
        "/experiments",
        json=early_spec.model_dump(mode="json"),
        headers={"Idempotency-Key": idempotency_key(early_spec)},
    )
    assert early.status_code == 202, early.text
    early_id = early.json()["id"]

    first = invoke(*args)
    assert first.exit_code == 0, first.output + service.log.read_text()[-3000:]

    report = (out / "REPORT.md").read_text()
    for name in PROTOCOLS:
        assert f"## {name}" in report
    for heading in ("## Software and machine", "## Summary", "## Assumptions that can change a figure"):
        assert heading in report
    images = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", report)
    assert len(images) >= len(PROTOCOLS)
    for rel in images:
        path = out / rel
        assert path.is_file(), rel
        assert path.read_bytes()[:8] == PNG, rel

    doc = json.loads((out / "results.json").read_text())
    assert set(doc["protocols"]) == set(PROTOCOLS)
    assert doc["environment"]["cores"] == os.cpu_count()
    for name, protocol in PROTOCOLS.items():
        entry = doc["protocols"][name]
        assert entry["status"] == "succeeded", (name, entry["error"])
        assert entry["runs"] == (1 if protocol.deterministic else 2)
        assert entry["spec"]["seed"] == 0 and entry["spec"]["set"]["training.size"] == 4
        assert entry["wall_seconds"] is not None and entry["wall_seconds"] > 0
        assert entry["figures"], name
        assert entry["rows"] and all(set(row["metrics"]) <= set(entry["metrics"]) for row in entry["rows"])
        for row in entry["rows"]:
            for stat in row["metrics"].values():
                assert set(stat) >= {"mean", "std", "n", "values"}
                assert len(stat["values"]) == row["runs"]
    assert doc["protocols"]["haea-robots"]["experiment_id"] == early_id
    assert doc["protocols"]["haea-robots"]["reused"] is True
    ids = {name: entry["experiment_id"] for name, entry in doc["protocols"].items()}
    total = service.http.get("/experiments", params={"limit": 1}).json()["total"]

    start = time.monotonic()
    second = invoke(*args)
    elapsed = time.monotonic() - start
    assert second.exit_code == 0, second.output
    again = json.loads((out / "results.json").read_text())
    assert {name: entry["experiment_id"] for name, entry in again["protocols"].items()} == ids
    assert all(entry["reused"] for entry in again["protocols"].values())
    assert service.http.get("/experiments", params={"limit": 1}).json()["total"] == total
    assert again["protocols"]["nn-seeded"]["rows"] == doc["protocols"]["nn-seeded"]["rows"]
    assert elapsed < 20, f"the resumed invocation took {elapsed:.1f} s"


def test_local_study_with_batches_equals_the_library(tmp_path):
    """--local --batch: protocols on this machine's pool, runs of a cell trained together; the report's
    numbers are run_experiment's, run by run (the service's equal those too: the test above)."""
    from motionlearn.study.runner import run_experiment

    out = tmp_path / "local"
    names = ["haea-convergence", "nn-dependent", "nn-seeded"]
    result = invoke("--runs", "2", "--local", "--batch", "0", "--out", str(out), "--protocols", *names, "--set", *SMOKE)
    assert result.exit_code == 0, result.output
    doc = json.loads((out / "results.json").read_text())
    assert set(doc["protocols"]) == set(names)
    assert doc["invocation"]["command"].endswith("--local --batch-runs 0")  # the canonical spelling of --batch
    for spec in rep.study_specs(names, 2, 0, parse_set_args(SMOKE)):
        expected = run_experiment(spec, workers=1).summary["rows"]
        rows = doc["protocols"][spec.protocol]["rows"]
        assert len(rows) == len(expected) > 0
        for got, want in zip(rows, expected):
            assert {m: st["values"] for m, st in got["metrics"].items()} == {
                m: [None if v is None or not math.isfinite(v) else v for v in st["values"]]
                for m, st in want["metrics"].items()
            }
    report = (out / "REPORT.md").read_text()
    assert "## nn-seeded" in report and "Run on this machine's process pool" in report and "`None`" not in report

    # carried into a new study: the protocols with the same spec come from the report (numbers, run times,
    # figures), the one it lacks is run; a different spec is not carried; a folder without a report is refused
    again = tmp_path / "again"
    result = invoke(
        "--runs",
        "2",
        "--local",
        "--out",
        str(again),
        "--protocols",
        *names,
        "step-response",
        "--set",
        *SMOKE,
        "--carry",
        str(out),
    )
    assert result.exit_code == 0, result.output
    assert f"--carry {out}: haea-convergence, nn-dependent, nn-seeded carried" in result.output
    assert "reproducing 1 protocol(s), 2 runs: step-response" in result.output
    doc2 = json.loads((again / "results.json").read_text())
    for name in names:
        was, now = doc["protocols"][name], doc2["protocols"][name]
        assert now["rows"] == was["rows"] and now["run_seconds"] == was["run_seconds"]
        assert now["runs_succeeded"] == was["runs_succeeded"] > 0 and now["carried_from"]["report"] == str(out)
        assert now["figures"] == was["figures"] and all((again / f).is_file() for f in now["figures"])
    assert doc2["protocols"]["step-response"]["carried_from"] is None
    assert doc2["invocation"]["command"].endswith(f"--carry {out}")
    assert "(carried: from " in (again / "REPORT.md").read_text()
    assert "- carried from earlier reports" in (again / "REPORT.md").read_text()
    assert "**partial**" not in (again / "REPORT.md").read_text() and "pending" not in doc2["invocation"]
    # carried again: the protocol keeps where it was computed, and says which report it came through
    third = tmp_path / "third"
    result = invoke(
        "--runs", "2", "--local", "--out", str(third), "--protocols", *names, "--set", *SMOKE, "--carry", str(again)
    )
    assert result.exit_code == 0, result.output
    doc3 = json.loads((third / "results.json").read_text())
    assert doc3["protocols"]["nn-seeded"]["carried_from"] == {
        **doc2["protocols"]["nn-seeded"]["carried_from"],
        "via": [str(again)],
    }
    assert f"nn-seeded from `{out}`" in (third / "REPORT.md").read_text()
    other = rep.study_specs(names, 3, 0, parse_set_args(SMOKE))
    assert carried_entries(out, other, tmp_path / "x") == {}

    # a default changed since (here haea-convergence's own alpha): the same spec resolves to another
    # configuration, so it is computed again, and the command says why; the other protocols still carry
    specs = rep.study_specs(names, 2, 0, parse_set_args(SMOKE))
    before = _ALL_PROTOCOLS["haea-convergence"]
    _ALL_PROTOCOLS["haea-convergence"] = dataclasses.replace(before, defaults={**before.defaults, "fitness.alpha": 0.8})
    try:
        refused: dict = {}
        found = carried_entries(out, specs, tmp_path / "x", refused)
        assert {e.protocol for e in found.values()} == set(names) - {"haea-convergence"}
        assert "resolves otherwise today" in refused["haea-convergence"]
        changed = invoke(
            "--runs",
            "2",
            "--local",
            "--num-cpus",
            "1",
            "--out",
            str(tmp_path / "changed"),
            "--protocols",
            "haea-convergence",
            "--set",
            *SMOKE,
            "--carry",
            str(out),
        )  # in process
        assert changed.exit_code == 0, changed.output
        assert "haea-convergence not carried: the same spec resolves otherwise today" in changed.output
        assert "reproducing 1 protocol(s)" in changed.output
    finally:
        _ALL_PROTOCOLS["haea-convergence"] = before
    # a report from before the cells' configurations were recorded: nothing can be carried from it
    old = json.loads((out / "results.json").read_text())
    for doc_ in old["protocols"].values():
        for cell in doc_["cells"]:
            cell.pop("config_digest")
    shutil.copytree(out / "figures", tmp_path / "old" / "figures")
    (tmp_path / "old" / "results.json").write_text(json.dumps(old))
    refused = {}
    assert carried_entries(tmp_path / "old", specs, tmp_path / "x", refused) == {}
    assert set(refused) == set(names) and all("did not record" in why for why in refused.values())
    bad = invoke("--runs", "2", "--local", "--out", str(again), "--carry", str(tmp_path / "nothing"))
    assert bad.exit_code == 2 and "--carry" in bad.output and "cannot be read" in bad.output

    bad = invoke("--local", "--server", "http://127.0.0.1:9", "--out", str(out))
    assert bad.exit_code == 2 and "--local" in bad.output
    bad = invoke("--batch", "2", "--server", "http://127.0.0.1:9", "--out", str(out))
    assert bad.exit_code == 2 and "--server" in bad.output and "MOTIONLEARN_BATCH_RUNS" in bad.output


def test_embedded_service_with_batches_equals_the_library(tmp_path):
    """reproduce --batch without --server: the embedded service's worker trains runs in one Ray task
    (serve --batch-runs; nn-dependent's 2, 3 and 4 DOF cells have networks of other sizes, so each batch
    holds runs of one cell: test_worker.py mixes cells); every run's numbers are still run_experiment's."""
    from motionlearn.study.runner import run_experiment

    out = tmp_path / "embedded"
    names = ["nn-dependent"]
    result = invoke("--runs", "3", "--batch", "0", "--out", str(out), "--protocols", *names, "--set", *SMOKE)
    assert result.exit_code == 0, result.output + (out / "serve.log").read_text()[-3000:]
    doc = json.loads((out / "results.json").read_text())
    assert doc["invocation"]["command"].endswith("--batch-runs 0")  # the canonical spelling of --batch
    assert "--batch-runs 0" in doc["invocation"]["service"]
    import sqlite3

    conn = sqlite3.connect(out / "data" / "motionlearn.sqlite")
    try:  # a batch is leased in one transaction: its runs share started_at (3 runs / 2 CPUs: runs 0 and 1)
        starts = conn.execute(
            "SELECT cell_index, count(DISTINCT started_at), max(attempt) FROM runs "
            "GROUP BY cell_index ORDER BY cell_index"
        ).fetchall()
    finally:
        conn.close()
    assert starts == [(0, 2, 1), (1, 2, 1), (2, 2, 1)]
    (spec,) = rep.study_specs(names, 3, 0, parse_set_args(SMOKE))
    expected = run_experiment(spec, workers=1).summary["rows"]
    rows = doc["protocols"]["nn-dependent"]["rows"]
    assert len(rows) == len(expected) == 3  # 2, 3 and 4 DOF
    for got, want in zip(rows, expected):
        assert {m: st["values"] for m, st in got["metrics"].items()} == {
            m: [None if v is None or not math.isfinite(v) else v for v in st["values"]]
            for m, st in want["metrics"].items()
        }


def test_a_killed_study_keeps_its_finished_protocols_for_carry(tmp_path):
    """The report is written again as each protocol ends: a study killed mid-way (a crash, a machine gone)
    leaves a partial report of what finished, which --carry takes up (here, into a new folder)."""
    out = tmp_path / "study"
    # nn runs that outlast the test's patience: a sample that never reaches e_NN trains for 10^7 epochs
    sets = [*SMOKE[1:], "network.max_iterations=10000000", "network.error_limit=1e-15"]
    cmd = [
        sys.executable,
        "-m",
        "services.cli.main",
        "reproduce",
        "--runs",
        "1",
        "--local",
        "--num-cpus",
        "1",
        "--out",
        str(out),
        "--protocols",
        "haea-convergence",
        "nn-dependent",
        "--set",
        *sets,
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 300
        while not (out / "REPORT.md").is_file():
            assert proc.poll() is None, proc.stdout.read()
            assert time.monotonic() < deadline, "no partial report after 300 s"
            time.sleep(0.2)
        time.sleep(1.0)  # the report's files are written one after the other
    finally:
        proc.kill()
        proc.wait(30)
    report = (out / "REPORT.md").read_text()
    assert "**partial**: 1 of 2 protocols finished; pending: nn-dependent" in report
    doc = json.loads((out / "results.json").read_text())
    assert set(doc["protocols"]) == {"haea-convergence"} and doc["invocation"]["pending"] == ["nn-dependent"]
    again = invoke(
        "--runs",
        "1",
        "--local",
        "--out",
        str(tmp_path / "again"),
        "--protocols",
        "haea-convergence",
        "--set",
        *sets,
        "--carry",
        str(out),
    )
    assert again.exit_code == 0, again.output
    assert "haea-convergence carried" in again.output and "reproducing 0 protocol(s)" in again.output
    final = json.loads((tmp_path / "again" / "results.json").read_text())
    assert final["protocols"]["haea-convergence"]["rows"] == doc["protocols"]["haea-convergence"]["rows"]
