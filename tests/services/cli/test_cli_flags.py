"""One flag vocabulary: --num-cpus and --batch-runs everywhere; the old spellings still work, hidden,
with a deprecation note, and give the same results."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from motionlearn.cli import app as local_app
from services.cli.main import app as full_app

ARGS = ["run", "step-response", "--runs", "1", "--json"]


def _run(*flags: str):
    result = CliRunner().invoke(local_app, [*ARGS, *flags])
    assert result.exit_code == 0, result.output
    document = json.loads(result.stdout)
    document.pop("wall_seconds")
    return document, result.stderr


def test_old_spellings_work_with_a_note_and_the_same_results():
    new, quiet = _run("--num-cpus", "1", "--batch-runs", "1")
    assert "deprecated" not in quiet
    old, noted = _run("--workers", "1", "--batch", "1")
    assert old == new
    assert "--workers is deprecated; use --num-cpus" in noted and "--batch is deprecated; use --batch-runs" in noted
    short, _ = _run("-w", "1", "-b", "1")
    assert short == new


def test_help_shows_one_name_per_idea():
    runner = CliRunner()
    for app, command in (
        (local_app, ["run"]),
        (full_app, ["serve"]),
        (full_app, ["worker"]),
        (full_app, ["reproduce"]),
    ):
        text = runner.invoke(app, [*command, "--help"], env={"COLUMNS": "200"}).stdout
        assert "--num-cpus" in text and "--batch-runs" in text, command
        assert "--workers" not in text and "--batch " not in text and "--batch\n" not in text, command


def test_the_command_starts_without_pydantic_the_protocols_or_the_service_libraries():
    """`motionlearn --help` stays fast: its modules defer the heavy ones to the commands that need them."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[3]
    code = (
        "import json, sys\nimport services.cli.main, motionlearn.cli\n"
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules} & {'pydantic', 'numpy', 'torch', "
        "'numba', 'ray', 'fastapi', 'sqlalchemy', 'httpx', 'uvicorn'}"
        " | {m for m in sys.modules if m.startswith('motionlearn.study.protocols')})))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=root,
        timeout=120,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(root), "HOME": str(Path.home())},
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == []


def test_the_clients_default_url_is_the_settings_one():
    from services.cli.main import DEFAULT_URL
    from services.settings import DEFAULT_URL as SETTINGS_URL, Settings

    assert DEFAULT_URL == SETTINGS_URL == Settings.model_fields["url"].default


def test_a_study_whose_out_is_a_file_is_refused_before_any_work(tmp_path):
    """reproduce and ablate with --out naming a file (or a folder under a file): one line naming --out, exit 2,
    before anything runs (it used to run the whole study and die making the folder, the results lost)."""
    taken = tmp_path / "a-file"
    taken.write_text("keep me")
    for out in (taken, taken / "below"):
        for command in (
            ["reproduce", "--local", "-p", "haea-convergence", "--runs", "2"],
            ["ablate", "--local", "--runs", "2", "--fields", "haea.mutation", "--joints", "2"],
        ):
            result = CliRunner().invoke(full_app, [*command, "--out", str(out)])
            assert result.exit_code == 2, (command, result.output)
            assert f"--out {out}" in result.output and "Traceback" not in result.output, result.output
            assert "reproducing 1" not in result.output and "runs, wall" not in result.output  # nothing ran
    assert taken.read_text() == "keep me"
