"""The CLI explains itself: version, flags shown as flags, did-you-mean, the keys listing, sweeps,
warnings before work, metric definitions (exit codes and messages, through real subprocesses)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from motionlearn.core import glossary
from motionlearn.study.experiment import plan, plan_warnings
from motionlearn.core.speckeys import config_keys, key_lines
from motionlearn.core.spec import LEARNER_FIELDS, ExperimentSpec, RunConfig
from motionlearn.core.paths import SpecError, parse_sweep_args, spec_document
from motionlearn.core.text import did_you_mean, suggest

ROOT = Path(__file__).resolve().parents[3]


def cli(*args, module="motionlearn.cli"):
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )


def test_version_and_flags_shown_as_flags():
    proc = cli("--version")
    assert proc.returncode == 0 and proc.stdout.startswith("motionlearn ") and proc.stdout.split()[1][0].isdigit()
    help_text = cli("run", "--help").stdout
    assert "--json" in help_text and "--yes" in help_text and "<bool>" not in help_text
    assert "<int>" in help_text  # options that take a value still say what


@pytest.mark.parametrize(
    "sets, expected",
    [
        (["robot.joint=2"], "did you mean 'robot.joints'?"),
        (["joints=2"], "did you mean 'robot.joints'?"),
        (["network.hiden=[6,6]"], "did you mean 'network.hidden'?"),
    ],
)
def test_unknown_key_suggests_the_right_one(sets, expected):
    proc = cli("run", "nn-seeded", *[f"--set={s}" for s in sets])
    assert proc.returncode == 2, proc.stderr
    assert expected in proc.stderr and "motionlearn schema --keys" in proc.stderr


def test_unknown_protocol_and_short_tuple():
    proc = cli("run", "nn-seded")
    assert (
        proc.returncode == 2 and "did you mean 'nn-seeded'?" in proc.stderr and "motionlearn protocols" in proc.stderr
    )
    short = cli("run", "nn-seeded", "--set", "network.hidden=[6]")
    assert short.returncode == 2
    assert "network.hidden: item 2 is missing (too few items); got [6]" in short.stderr
    assert "Field required" not in short.stderr


def test_suggestions_unit():
    assert suggest("robot.joint", ["robot.joints", "robot.joint_limit"]) == ["robot.joints"]
    assert suggest("zzz", ["robot.joints"]) == []
    assert did_you_mean("zzz", ["a"], "`x`") == " (`x` lists them)"


def test_schema_keys_lists_every_key_with_limits():
    proc = cli("schema", "--keys")
    lines = proc.stdout.splitlines()
    assert proc.returncode == 0 and 20 < len(lines) < 200
    joints = next(line for line in lines if line.startswith("robot.joints "))
    assert "integer = 3" in joints and ">=1" in joints and "<=8" in joints
    # every key it lists is accepted by --set with its own default (the listing is the truth); a learner's own
    # field with that learner (the network group's variants, each listed "<learner> only")
    for key in config_keys():
        owner = [name for name, own in LEARNER_FIELDS.items() if key.path.removeprefix("network.") in own]
        assert key.description.startswith(f"{owner[0]} only") if owner else "only:" not in key.description
        learner = {"network.learner": owner[0]} if owner else {}
        spec = ExperimentSpec(protocol="haea-grid", runs=1, set={key.path: key.default, **learner})
        plan(spec)
    assert len(key_lines()) == len(config_keys()) == len(lines)
    assert {k.path.split(".")[0] for k in config_keys()} == set(RunConfig.model_fields)


def test_sweep_flag_parses_lists_numbers_and_words():
    assert parse_sweep_args(["robot.joints=2,3"]) == {"robot.joints": [2, 3]}
    assert parse_sweep_args(["network.hidden=[6,6],[8,8]"]) == {"network.hidden": [[6, 6], [8, 8]]}
    assert parse_sweep_args(["targets.sampler=workspace,joint-space"]) == {
        "targets.sampler": ["workspace", "joint-space"]
    }
    with pytest.raises(SpecError, match="key=v1,v2"):
        parse_sweep_args(["robot.joints"])
    doc = spec_document("haea-robots", sweeps=["robot.joints=2,3", "haea.population=4,6"])
    assert [c.overrides for c in plan(ExperimentSpec.model_validate(doc))] == [
        {"robot.joints": 2, "haea.population": 4},
        {"robot.joints": 2, "haea.population": 6},
        {"robot.joints": 3, "haea.population": 4},
        {"robot.joints": 3, "haea.population": 6},
    ]


def test_sweep_through_the_cli_runs_the_grid():
    proc = cli(
        "run",
        "haea-robots",
        "--sweep",
        "robot.joints=2,3",
        "--set",
        "targets.count=1",
        "--set",
        "haea.generations=2",
        "--runs",
        "2",
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert [c["params"] for c in doc["cells"]] == [{"robot.joints": 2}, {"robot.joints": 3}]


def test_warnings_before_work():
    unread = plan_warnings(ExperimentSpec(protocol="haea-grid", set={"network.hidden": [6, 6]}))
    assert unread == ["--set network.hidden: haea-grid never reads it, so it changes no number"]
    widened = plan_warnings(ExperimentSpec(protocol="nn-seeded", set={"robot.joints": 5}))
    assert len(widened) == 1 and "no cell of nn-seeded has that value (2, 3, 4)" in widened[0]
    assert "all 3 cells" in widened[0] and "--sweep" in widened[0]
    assert plan_warnings(ExperimentSpec(protocol="nn-seeded", set={"robot.joints": 2})) == []
    assert plan_warnings(ExperimentSpec(protocol="nn-seeded", set={"seeded.beta": 0.3})) == []
    assert plan_warnings(ExperimentSpec(protocol="nn-dependent", set={"seeded.beta": 0.3}))  # not seeded: unread
    # the CLI prints them on stderr before the run (no terminal: no question asked)
    proc = cli("run", "haea-grid", "--runs", "2", "--set", "haea.generations=1", "--set", "network.hidden=[6,6]")
    assert proc.returncode == 0 and proc.stderr.startswith("warning: --set network.hidden: haea-grid never reads it")


def test_metrics_defined_in_protocols_json_and_under_tables():
    proc = cli("protocols", "--json")
    docs = {p["name"]: p for p in json.loads(proc.stdout)}
    dt = next(m for m in docs["nn-seeded"]["metrics"] if m["name"] == "DT_m")
    assert dt == glossary.lookup("DT_m").to_json() and dt["unit"] == "mu" and dt["better"] == "lower"
    table = cli("protocols").stdout
    assert "DT_m [mu]: median over the test targets" in table and "a link is 80 mu" in table
    run = cli("run", "step-response")
    assert run.returncode == 0 and "settling_time [s]: time until the response stays within 2 %" in run.stdout


def test_api_serves_metric_definitions(live_server, migrated_db, tmp_path):
    import shutil

    from services.settings import Settings

    shutil.copy(migrated_db, tmp_path / "motionlearn.sqlite")
    with live_server(Settings(data_dir=tmp_path)) as server:
        body = server.http.get("/protocols").json()
    seeded = next(p for p in body["protocols"] if p["name"] == "nn-seeded")
    assert [m["name"] for m in seeded["metric_definitions"]] == seeded["metrics"]
    assert seeded["metric_definitions"][seeded["metrics"].index("DT_m")]["unit"] == "mu"


def test_progress_captions_in_words():
    from services.cli.main import _progress_text, running_words

    assert (
        running_words({"done": 6, "total": 120, "queue": 0, "ts": 6})
        == "targets 6/120, training set 6, retraining queue 0"
    )
    assert running_words({"targets_done": 3, "targets_total": 10}) == "targets 3/10"
    assert running_words({}) == ""
    info = {
        "status": "running",
        "progress": {
            "runs_done": 1,
            "runs_total": 4,
            "runs_succeeded": 1,
            "runs_failed": 0,
            "runs_running": 2,
            "running": {"done": 6, "total": 120, "ts": 6},
        },
    }
    assert _progress_text(info) == (
        "running: 1/4 runs (1 succeeded, 0 failed, 2 running) · in the running runs: targets 6/120, training set 6"
    )
    info["progress"].update(work_fraction=0.3, eta="2026-12-21T17:42:10.5+00:00")
    assert _progress_text(info).endswith(" · 30% of the work done, finishing about 2026-12-21 17:42 UTC at this pace")
    info["status"] = "cancelled"
    assert "work done" not in _progress_text(info)


@pytest.mark.parametrize("command", ["serve", "api"])
def test_a_busy_port_is_refused_before_any_work(tmp_path, command):
    """Another program listens on the port: a clear error naming it, and nothing started (no database
    file: the check comes before the store, and so before Ray)."""
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = cli(command, "--port", str(port), "--data-dir", str(tmp_path / "data"), module="services.cli.main")
    assert proc.returncode == 1, proc.stderr
    assert f"port {port} on 127.0.0.1 is already in use" in proc.stderr and "--port" in proc.stderr
    assert "Errno" not in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "data" / "motionlearn.sqlite").exists()


def test_a_bad_set_value_beside_a_sweep_is_named_by_its_set_key():
    """issue 27: the --set field at fault, not the sweep over another field of its group; a sweep's own bad value
    names its key and the cell's value."""
    proc = cli("run", "haea-robots", "--sweep", "haea.generations=1,2", "--set", "haea.population=1", "--runs", "1")
    assert proc.returncode == 2 and "set.haea.population: " in proc.stderr and "sweep" not in proc.stderr, proc.stderr
    swept = cli("run", "haea-robots", "--sweep", "haea.generations=1,0", "--runs", "1")
    assert swept.returncode == 2, swept.stderr
    assert "sweep.haea.generations: " in swept.stderr and "(in the cell haea.generations=0)" in swept.stderr
