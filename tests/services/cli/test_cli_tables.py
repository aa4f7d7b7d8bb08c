"""CLI tables and progress lines that fit the terminal (issue 27 item 6): a per-cell summary first, the
per-target rows behind --per-target, no value or heading cut at any width, `status --follow`, the follow line's
ETA kept, a local run's time to go from its first finished target.

The server tests use tests/services/cli/test_cli_client.py's real uvicorn server and its runs completed through the store
(test_api.fake_result: metric i of target t in run r of cell c is 10 c + t + r / 10 + i, the numbers the
expected means below are computed from)."""

from __future__ import annotations

import io
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

from rich.console import Console

from motionlearn.report.tables import Column, fit_line, fit_table, fmt
from services.cli.main import _progress_text
from tests.services.api.test_api import CELLS, PROTOCOL, complete_all
from tests.services.cli.test_cli_client import api, cli  # noqa: F401 (the fixture)

ROOT = Path(__file__).resolve().parents[3]


def _whole(number: str, text: str) -> bool:
    """``number`` appears in ``text`` as a whole number (not a part of a longer one, not cut)."""
    return re.search(rf"(?<![\d.]){re.escape(number)}(?![\d.…])", text) is not None


def test_results_print_one_line_per_cell_that_fits_100_columns(api):  # noqa: F811
    experiment_id = cli(api, "submit", PROTOCOL, "--runs", "2").stdout.strip()
    complete_all(api.store)
    table = cli(api, "results", experiment_id, env={"COLUMNS": "100"})
    assert table.exit_code == 0, table.output
    out = table.stdout
    assert all(len(line) <= 100 for line in out.splitlines()), out
    assert "…" not in out and "per target" not in out, out  # no per-target rows, nothing cut
    # per cell: each run's mean over its two targets (10 c + 0.5 + r / 10 + i), then mean ± std over runs 0, 1
    std = fmt((2 * 0.05**2) ** 0.5)
    for cell in range(CELLS):
        assert _whole(fmt(10 * cell + 0.55), out) and f"± {std}" in out, (cell, out)
    rows = [line for line in out.splitlines() if re.match(r"│ +\d+ │", line)]
    assert len(rows) == CELLS, out  # one line per cell: its parameters fit on one line at 100 columns
    per_target = cli(api, "results", experiment_id, "--per-target", env={"COLUMNS": "100"}).stdout
    assert "per target" in per_target and "target" in per_target
    assert _whole(fmt(10 * 1 + 1 + 0.05), per_target)  # cell 1, target 1, metric 0: mean of runs 0 and 1
    assert all(len(line) <= 100 for line in per_target.splitlines())
    narrow = cli(api, "results", experiment_id, env={"COLUMNS": "60"}).stdout
    assert all(len(line) <= 60 for line in narrow.splitlines()), narrow
    assert "(not shown at 60 columns: " in narrow and "…" not in narrow


def test_list_takes_the_width_it_needs_when_piped_and_fits_a_narrow_terminal(api):  # noqa: F811
    name = "a long name of an experiment that says what it is for " * 2
    experiment_id = cli(api, "submit", PROTOCOL, "--runs", "1", "--name", name.strip()).stdout.strip()
    piped = cli(api, "list", env={"COLUMNS": None})
    assert piped.exit_code == 0, piped.output
    assert name.strip() in piped.stdout, piped.stdout  # one line: not wrapped at Rich's 80 columns
    narrow = cli(api, "list", env={"COLUMNS": "70"}).stdout
    assert all(len(line) <= 70 for line in narrow.splitlines()) and experiment_id in narrow, narrow
    assert "…" not in narrow


def test_fit_table_never_cuts_a_value_or_a_heading():
    heads = ["cell", "parameters", "generations_mean", "generations_seeded", "DT_m", "f_min_feasible"]
    rows = [
        ["0", "robot.joints=2 network.hidden=[6, 6]", "12.34 ± 0.5678", "-3.25 ± 10.5", "47.82 ± 1.234", "1 ± 0"],
        ["1", "robot.joints=3 network.hidden=[8, 8]", "1234 ± 0.00123", "7 ± 0", "5.5", "0.5000 ± 0.2500"],
    ]
    columns = [Column(heads[0], "right"), Column(heads[1])] + [Column(h, "right", optional=True) for h in heads[2:]]
    for width in (200, 90, 60, 45):
        table, dropped = fit_table(columns, rows, width=width)
        screen = Console(width=width, record=True, file=io.StringIO())
        screen.print(table)
        text = screen.export_text()
        assert all(len(line) <= width for line in text.splitlines()), (width, text)
        shown = [h for h in heads if h not in dropped]
        assert shown[:2] == ["cell", "parameters"] and dropped == [h for h in heads if h not in shown]
        assert dropped == heads[len(shown) :]  # left out from the last
        for head in shown:
            assert head in text, (width, head, text)  # whole: generations_mean and generations_seeded differ
        for row in rows:
            for head, value in zip(heads, row):
                if head in shown and head != "parameters":
                    for number in re.findall(r"-?[\d.]+", value):
                        assert _whole(number, text), (width, number, text)
    assert "…" not in text
    assert fit_table(columns, rows, width=200)[1] == []


def test_the_follow_line_keeps_its_eta_at_any_width():
    info = {
        "status": "running",
        "progress": {
            "runs_done": 12,
            "runs_total": 90,
            "runs_succeeded": 11,
            "runs_failed": 1,
            "runs_running": 2,
            "running": {"done": 6, "total": 120, "ts": 6, "queue": 3, "work_done": 10, "work_total": 100},
            "work_fraction": 0.31,
            "eta": "2026-12-21T17:42:10.5+00:00",
        },
    }
    whole = _progress_text(info)
    assert len(whole) > 150 and whole.endswith("finishing about 2026-12-21 17:42 UTC at this pace")
    for width in (200, 120, 100, 80, 60, 45):
        line = _progress_text(info, width)
        assert len(line) <= width and "17:42 UTC" in line and line.startswith("running: 12/90 runs"), (width, line)
    # the running runs' words go first, then the outcomes; the ETA whole while it fits beside the runs
    assert _progress_text(info, 100) == (
        "running: 12/90 runs · 31% of the work done, finishing about 2026-12-21 17:42 UTC at this pace"
    )
    assert _progress_text(info, 46) == "running: 12/90 runs, finishing about 17:42 UTC"
    assert _progress_text(info, 45) == "running: 12/90 runs, ETA 17:42 UTC"
    assert fit_line([("a", 2), ("bb", 0), ("cc", 1)], 6) == "a, cc" and fit_line([("a", 2), ("bb", 0)], None) == "a, bb"


def test_status_follow_reattaches_until_the_experiment_ends(api):  # noqa: F811
    experiment_id = cli(api, "submit", PROTOCOL, "--runs", "1").stdout.strip()
    worker = threading.Thread(target=lambda: (time.sleep(0.5), complete_all(api.store)), daemon=True)
    worker.start()
    followed = cli(api, "status", experiment_id, "--follow")
    worker.join()
    assert followed.exit_code == 0, followed.output
    assert f"queued: 0/{CELLS} runs" in followed.stderr and f"succeeded: {CELLS}/{CELLS} runs" in followed.stderr
    assert experiment_id in followed.stdout and f"succeeded: {CELLS}/{CELLS} runs" in followed.stdout
    cancelled = cli(api, "submit", PROTOCOL, "--runs", "1").stdout.strip()
    api.store.cancel_experiment(cancelled)
    again = cli(api, "status", cancelled, "--follow")
    assert again.exit_code == 1 and f"experiment {cancelled} cancelled" in again.stderr


def _local_run(*flags: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "motionlearn.cli",
            "run",
            "haea-robots",
            "--runs",
            "2",
            "--set",
            "targets.count=3",
            "--set",
            "haea.generations=2",
            "--set",
            "robot.joints=2",
            *flags,
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )


def test_a_local_run_gives_its_time_to_go_from_the_first_finished_target():
    """Before any run has ended (0/2 runs) the line has a share of the work and a time to go, in this process
    and in the pool (whose runs reported nothing until they ended)."""
    for cpus in ("1", "2"):
        proc = _local_run("--num-cpus", cpus)
        assert proc.returncode == 0, proc.stderr
        first = next(line for line in proc.stderr.splitlines() if line.startswith("haea-robots: "))
        assert re.match(r"haea-robots: 0/2 runs, \d+% of the work, about (\d+ min )?\d+ s to go", first), proc.stderr
        assert "2/2 runs" in proc.stderr or "2 runs in" in proc.stderr
