"""The ``motionlearn`` command: the science's local commands plus the service's (its console entry point).

``main`` (``motionlearn``, ``python -m services.cli.main``) is ``motionlearn.cli``'s local commands
(run, protocols, schema) and, added by ``register(app)``, the service's:

- ``serve``: the embedded default: upgrade the database, start a local Ray and the queue
  worker (in a thread) and the API (uvicorn), all in this process;
- ``api`` / ``worker``: one of the two, for deployments (the database must be upgraded:
  ``db upgrade``); ``db upgrade`` / ``db backup PATH``;
- ``submit``, ``status``, ``list``, ``results``, ``weights``, ``cancel``: clients of the API at
  ``--server`` (or ``MOTIONLEARN_URL``, default http://127.0.0.1:8000).

Heavy modules (fastapi, uvicorn, ray, sqlalchemy, httpx) are imported inside the commands, so
``motionlearn --help`` stays fast: those function-level imports are for start-up time only.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer

from motionlearn import cli as local_cli
from motionlearn.report.tables import Column, console, fit_line, print_summary, print_table
from motionlearn.core.text import printable
from motionlearn.learning.progress import progress_words
from services.cli import analysis as cli_analysis, imports as cli_import
from services.cli.serving import DataDirOpt, PortOpt, settings_from, api, db_backup, db_upgrade, serve, worker
from services.studies.ablate import ablate
from services.cli.common import DEFAULT_URL, ExperimentIdArg, RunIdArg, ServerOpt, TokenOpt
from services.cli.common import client as _client
from services.cli.common import err as _err
from services.cli.common import fail as _fail
from services.cli.common import text as _text
from services.cli.common import when as _when
from services.studies.reproduce import reproduce

if TYPE_CHECKING:
    from services.client import Client

TERMINAL = ("succeeded", "failed", "cancelled")
FOLLOW_WAIT_SECONDS = 30.0
FOLLOW_BAR = 20
"""Columns of the follow line's bar (beside it: runs done / total and the time elapsed, about 22 columns)."""

# ------------------------------------------------------------------ clients of the API


def _spec_document(
    spec_or_protocol: str, runs: int | None, seed: int | None, sets: list[str], name: str | None, sweeps: list[str] = ()
) -> dict[str, Any]:
    """The POST /experiments body (the server validates it)."""
    from motionlearn.core.paths import SpecError, spec_document  # start-up time, as in settings_from

    try:
        return spec_document(spec_or_protocol, runs=runs, seed=seed, sets=sets, name=name, sweeps=sweeps)
    except SpecError as exc:
        _fail(str(exc), 2)


def _warn_before_submit(document: dict[str, Any], yes: bool) -> None:
    """The local plan's warnings (``motionlearn.study.experiment.plan_warnings``) before the server does any work.

    A spec this process cannot plan (a plug-in only the server has) is left to the server to judge."""
    # start-up time, as in settings_from
    from motionlearn.study.experiment import plan
    from motionlearn.core.spec import ExperimentSpec
    from motionlearn.core.paths import SpecError

    try:
        spec = ExperimentSpec.model_validate(document)
        plan(spec)
    except (ValueError, SpecError):
        return
    local_cli.confirm_plan(spec, yes)


def _progress_text(info: dict[str, Any], width: int | None = None) -> str:
    """The status line: runs, their outcomes, the running runs' words, the share of work and the ETA; fitted to
    ``width`` (None: whole) by leaving out the least telling parts first, the ETA last and never cut (shortened
    to its time of day, then to the time alone)."""
    p = info["progress"]
    parts = [
        (f"{info['status']}: {p['runs_done']}/{p['runs_total']} runs", 5),
        (f" ({p['runs_succeeded']} succeeded, {p['runs_failed']} failed, {p['runs_running']} running)", 1),
    ]
    words = running_words(p.get("running") or {})
    if words:
        parts.append((" · in the running runs: " + words, 0))
    etas: list[str] = []
    if info["status"] not in TERMINAL and p.get("work_fraction"):
        parts.append((f" · {p['work_fraction']:.0%} of the work done", 2))
        if p.get("eta"):
            when = _when(p["eta"])
            etas = [
                f", finishing about {when[:16]} UTC at this pace",
                f", finishing about {when[11:16]} UTC",
                f", ETA {when[11:16]} UTC",
            ]
    for eta in etas or [""]:  # the longest form of the ETA that fits beside the runs
        line = fit_line(parts + ([(eta, 6)] if eta else []), width, sep="")
        if width is None or (len(line) <= width and line.startswith(parts[0][0])):
            break
    return line


def running_words(running: dict[str, Any]) -> str:
    """``targets 6/120, training set 6, retraining queue 0, work 3%`` from ``{done, total, ts, queue, work_done,
    work_total}`` (summed over the running runs)."""
    rest = dict(running)
    done, total = rest.pop("targets_done", rest.pop("done", None)), rest.pop("targets_total", rest.pop("total", None))
    parts = [f"targets {done}/{total}"] if done is not None and total else []
    words = progress_words(rest)
    return ", ".join(parts + ([words] if words else []))


def follow(client: Client, experiment_id: str) -> dict[str, Any]:
    """Show the experiment's progress until it is finished (long-polls with its ETag); returns its last state."""
    import time

    err = _err()
    info, etag = client.experiment(experiment_id)
    last, last_runs, last_time = None, None, 0.0
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn  # as in _text

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(bar_width=FOLLOW_BAR),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err,
        disable=not err.is_terminal,
    ) as bar:
        task = bar.add_task("", total=info["progress"]["runs_total"])
        while True:
            text = _progress_text(info)
            # on a terminal the line shares the width with the bar, the runs and the time: fitted, the ETA kept
            bar.update(
                task,
                description=_text(_progress_text(info, max(20, err.width - FOLLOW_BAR - 22))),
                completed=info["progress"]["runs_done"],
            )
            runs = (info["status"], info["progress"]["runs_done"])
            # logs and pipes: a line when a run finishes, else at most one every 10 s
            if not err.is_terminal and text != last and (runs != last_runs or time.monotonic() - last_time > 10):
                err.print(_text(text), highlight=False)
                last, last_runs, last_time = text, runs, time.monotonic()
            if info["status"] in TERMINAL:
                return info
            body, etag = client.experiment(experiment_id, wait=FOLLOW_WAIT_SECONDS, etag=etag)
            info = body if body is not None else info


def submit(
    spec: Annotated[str, typer.Argument(help="a spec .json file, or a protocol name (GET /protocols)")],
    runs: Annotated[
        Optional[int], typer.Option("--runs", "-n", help="repetitions per cell", show_default=False)
    ] = None,
    seed: Annotated[Optional[int], typer.Option("--seed", "-s", help="experiment seed", show_default=False)] = None,
    set_: Annotated[list[str], typer.Option("--set", help="override a field: key=value (repeatable)")] = [],
    sweep: Annotated[
        list[str],
        typer.Option(
            "--sweep",
            help="vary a field over values, one cell each: key=v1,v2,... (repeatable: the grid of all combinations)",
        ),
    ] = [],
    yes: Annotated[bool, typer.Option("--yes", "-y", help="submit without asking when the plan has warnings")] = False,
    name: Annotated[Optional[str], typer.Option("--name", help="a name for the experiment", show_default=False)] = None,
    follow_: Annotated[
        bool,
        typer.Option(
            "--follow",
            "-f",
            help="show progress until it finishes, then the results; exit 1 if it failed or was cancelled",
        ),
    ] = False,
    idempotency_key: Annotated[
        Optional[str],
        typer.Option(
            "--idempotency-key",
            help="resubmitting with the same key returns the same experiment (default: a fresh one)",
            show_default=False,
        ),
    ] = None,
    server: ServerOpt = DEFAULT_URL,
    token: TokenOpt = None,
) -> None:
    """Submit an experiment to the service and print its id."""
    document = _spec_document(spec, runs, seed, set_, name, sweep)
    _warn_before_submit(document, yes)
    with _client(server, token) as client:
        created = client.submit(document, idempotency_key=idempotency_key)
        typer.echo(_text(created["id"]).plain)
        if not follow_:
            _err().print(
                _text(f"{created['status']}: follow it with `motionlearn status {created['id']}`"), highlight=False
            )
            return
        try:
            info = follow(client, created["id"])
        except KeyboardInterrupt:
            _err().print(f"stopped following; the experiment goes on (`motionlearn status {created['id']}`)")
            raise typer.Exit(130) from None
        _print_results(client, created["id"])
    if info["status"] != "succeeded":
        _fail(f"experiment {created['id']} {info['status']}" + (f": {info['error']}" if info.get("error") else ""))


def _print_results(client: Client, experiment_id: str, per_target: bool = False) -> None:
    summary = client.results(experiment_id)
    if summary["rows"]:
        print_summary(summary, per_target=per_target)
        console().print(local_cli.metric_legend(summary["metrics"]), markup=False, highlight=False)
    if not summary["complete"]:
        _err().print(_text(f"{summary['status']}: the table covers the runs that succeeded so far"))


def status(
    experiment_id: ExperimentIdArg,
    as_json: Annotated[bool, typer.Option("--json", help="print the JSON document")] = False,
    follow_: Annotated[
        bool,
        typer.Option(
            "--follow",
            "-f",
            help="re-attach: show progress until it finishes "
            "(Ctrl-C leaves it running), then its status; exit 1 if it failed or "
            "was cancelled",
        ),
    ] = False,
    server: ServerOpt = DEFAULT_URL,
    token: TokenOpt = None,
) -> None:
    """Status and progress of an experiment (--follow: until it finishes)."""
    with _client(server, token) as client:
        info, _ = client.experiment(experiment_id)
        if follow_:
            try:
                info = follow(client, experiment_id)
            except KeyboardInterrupt:
                _err().print(
                    f"stopped following; the experiment goes on (`motionlearn status {experiment_id} "
                    "--follow` re-attaches)",
                    highlight=False,
                )
                raise typer.Exit(130) from None
    if as_json:
        typer.echo(json.dumps(info, indent=1))
    else:
        _status_grid(info)
    if follow_ and info["status"] != "succeeded":
        _fail(f"experiment {experiment_id} {info['status']}" + (f": {info['error']}" if info.get("error") else ""))


def _status_grid(info: dict[str, Any]) -> None:
    from rich.table import Table  # start-up time, as in _text

    grid = Table.grid(padding=(0, 2))
    spec = info["spec"]
    for key, value in (
        ("id", info["id"]),
        ("name", info["name"] or "-"),
        ("protocol", f"{info['protocol']} ({spec['runs']} runs per cell, seed {spec['seed']})"),
        ("status", _progress_text(info)),
        ("created", _when(info["created_at"])),
        ("finished", _when(info["finished_at"])),
        *((("tags", " ".join(info["tags"])),) if info.get("tags") else ()),
    ):
        grid.add_row(f"[bold]{key}[/]", _text(value))
    if info.get("notes"):
        grid.add_row("[bold]notes[/]", _text(info["notes"], lines=True))
    if info.get("error"):
        grid.add_row("[bold]error[/]", _text(info["error"], lines=True))
    console().print(grid)  # piped: 200 columns, not Rich's 80 (the status line whole)


def runs_(
    experiment_id: ExperimentIdArg,
    status_: Annotated[
        Optional[str], typer.Option("--status", help="only runs of this status", show_default=False)
    ] = None,
    cell: Annotated[
        Optional[int], typer.Option("--cell", min=0, help="only this cell's runs", show_default=False)
    ] = None,
    limit: Annotated[int, typer.Option("--limit", min=1, max=1000, help="runs per page")] = 50,
    cursor: Annotated[
        Optional[str],
        typer.Option(
            "--cursor", help="the page after this cursor (printed under the previous page)", show_default=False
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the page's JSON document")] = False,
    server: ServerOpt = DEFAULT_URL,
    token: TokenOpt = None,
) -> None:
    """An experiment's runs, a page at a time (cell, run, status, attempt, owner, wall time)."""
    with _client(server, token) as client:
        page = client.runs_page(experiment_id, status=status_, cell=cell, limit=limit, cursor=cursor)
    if as_json:
        typer.echo(json.dumps(page, indent=1))
        return
    columns = [
        Column(name, "right" if name in ("cell", "run", "attempt", "seconds") else "left", optional=name == "owner")
        for name in ("id", "cell", "run", "status", "attempt", "owner", "seconds")
    ]
    rows = [
        [
            run["id"],
            str(run["cell_index"]),
            str(run["run_index"]),
            run["status"],
            f"{run['attempt']}/{run['max_attempts']}",
            run["owner"] or "-",
            "-" if run["wall_seconds"] is None else f"{run['wall_seconds']:.1f}",
        ]
        for run in page["items"]
    ]
    print_table(columns, rows, title=f"runs of {experiment_id}" + (f" after {cursor}" if cursor else ""))
    if page["next_cursor"]:
        _err().print(
            _text(
                f"more: motionlearn runs {experiment_id} --cursor {page['next_cursor']}"
                + (f" --limit {limit}" if limit != 50 else "")
            ),
            highlight=False,
        )


def results(
    experiment_id: ExperimentIdArg,
    format_: Annotated[str, typer.Option("--format", help="table, json or csv")] = "table",
    per_target: Annotated[
        bool,
        typer.Option(
            "--per-target",
            help="after the per-cell table, one row per cell and target (protocols whose runs have targets)",
        ),
    ] = False,
    server: ServerOpt = DEFAULT_URL,
    token: TokenOpt = None,
) -> None:
    """The experiment's summary: one line per cell, mean ± std of each metric over its runs (--per-target: and
    one per cell and target)."""
    if format_ not in ("table", "json", "csv"):
        _fail(f"--format must be table, json or csv, not {format_!r}", 2)
    with _client(server, token) as client:
        if format_ == "csv":
            # CSV lines end in \r\n; anything else is escaped
            typer.echo(
                "\r\n".join(printable(line) for line in client.results_csv(experiment_id).split("\r\n")), nl=False
            )
        elif format_ == "json":
            typer.echo(json.dumps(client.results(experiment_id), indent=1))
        else:
            _print_results(client, experiment_id, per_target)


def weights(
    run_id: RunIdArg,
    out: Annotated[Path, typer.Option("--out", "-o", help="file to write")],
    server: ServerOpt = DEFAULT_URL,
    token: TokenOpt = None,
) -> None:
    """Download a run's trained networks (state_dict bytes), verifying their sha256."""
    with _client(server, token) as client:
        try:
            digest = client.download_weights(run_id, out)
        except ValueError as exc:
            _fail(str(exc))
    typer.echo(f"{out}: {out.stat().st_size} bytes, sha256 {digest} (verified)")


def cancel(
    experiment_id: ExperimentIdArg,
    server: ServerOpt = DEFAULT_URL,
    token: TokenOpt = None,
) -> None:
    """Cancel an experiment: its queued and running runs become cancelled at once (workers stop theirs)."""
    with _client(server, token) as client:
        info = client.cancel(experiment_id)
    p = info["progress"]
    typer.echo(
        _text(
            f"{experiment_id}: {info['status']} ({p['runs_cancelled']} runs cancelled, "
            f"{p['runs_succeeded']} had succeeded)"
        ).plain
    )


# ------------------------------------------------------------------ the quickstart's main job

DEMO_SPEC: dict[str, Any] = {
    "protocol": "nn-seeded",
    "name": "demo: 2-DOF arm learning to reach, networks seeding HAEA",
    "runs": 4,
    "seed": 0,
    "set": {"robot.joints": 2},
}
"""The main job of the quickstart: the source's improved loop on the 2-DOF robot, at source parameters."""


def demo(
    data_dir: DataDirOpt = None,
    port: PortOpt = None,
    keep: Annotated[
        Optional[bool],
        typer.Option(
            "--keep/--no-keep",
            show_default=False,
            help="keep the service running afterwards (dashboard at its URL) "
            "until Ctrl-C (default: when run from a terminal)",
        ),
    ] = None,
    runs: Annotated[
        Optional[int], typer.Option("--runs", "-n", help="repetitions (default 4)", show_default=False)
    ] = None,
    set_: Annotated[list[str], typer.Option("--set", help="override a field of the demo: key=value")] = [],
) -> None:
    """Start the embedded service, submit the demo experiment, follow it and print its table.

    Re-running reuses the finished experiment (same idempotency key) instead of computing it again.
    """
    import hashlib
    import sys
    import time

    from motionlearn.core.paths import SpecError, parse_set_args  # start-up time: pydantic, httpx
    from services.serve_process import ServeError, serve_process

    settings = settings_from(data_dir=data_dir)
    if keep is None:
        keep = sys.stdin.isatty() and sys.stderr.isatty()
    try:
        overrides = parse_set_args(set_)
    except SpecError as exc:
        _fail(f"--set {exc.path}: {exc.message}", 2)
    document = {**DEMO_SPEC, "set": {**DEMO_SPEC["set"], **overrides}, **({"runs": runs} if runs else {})}
    key = "demo-" + hashlib.sha256(json.dumps(document, sort_keys=True).encode()).hexdigest()[:16]
    err = _err()
    err.print(f"starting the embedded service (data in {settings.data_dir})", highlight=False)
    started = time.monotonic()
    info = created = None
    try:
        with (
            serve_process(
                Path.cwd(),
                data_dir=settings.data_dir,
                log=None,
                port=port,
                num_cpus=None,
                inherit_env=True,
                stop_timeout=60,
            ) as server,
            _client(server.url, settings.api_token) as client,
        ):
            created = client.submit(document, idempotency_key=key)
            link = f"{server.url}/ui#/experiments/{created['id']}"
            err.print(
                f"experiment {created['id']}: {document['name']} ({document['runs']} runs); dashboard: {link}",
                highlight=False,
            )
            info = follow(client, created["id"])
            _print_results(client, created["id"])
            if keep:
                err.print(f"the dashboard stays up at {link}: press Ctrl-C to stop the service", highlight=False)
                try:
                    server.process.wait()
                except KeyboardInterrupt:
                    err.print("Ctrl-C: stopping the service")
    except ServeError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        _fail("interrupted: the service stopped; run the same command again to go on where it stopped", 130)
    if not keep:
        err.print(
            f"to see it again in the dashboard: motionlearn serve --data-dir {printable(str(settings.data_dir))}, "
            f"then open http://127.0.0.1:8000/ui#/experiments/{created['id']}",
            highlight=False,
            markup=False,
        )
    p = info["progress"]
    summary = f"experiment {created['id']} {info['status']}: {p['runs_succeeded']}/{p['runs_total']} runs succeeded"
    if info["status"] != "succeeded":
        _fail(summary)
    err.print(f"[green]demo finished[/]: {summary} ({_elapsed(time.monotonic() - started)})", highlight=False)


def _elapsed(seconds: float) -> str:
    minutes, rest = divmod(int(round(seconds)), 60)
    return f"{minutes} min {rest} s" if minutes else f"{rest} s"


def register(app: typer.Typer) -> None:
    """Add the service commands to a Typer app (``main``'s, which holds the local ones too)."""
    for name, fn in (
        ("demo", demo),
        ("serve", serve),
        ("api", api),
        ("worker", worker),
        ("submit", submit),
        ("status", status),
        ("runs", runs_),
        ("results", results),
        ("weights", weights),
        ("cancel", cancel),
    ):
        app.command(name)(fn)
    cli_analysis.register(app)  # list, tag, compare
    app.command("import")(cli_import.import_)  # a committed report's experiments into a store
    app.command("reproduce")(reproduce)
    app.command("ablate")(ablate)  # MODEL.md section 6's ablations as experiments
    db = typer.Typer(help="The service's SQLite database: upgrade the schema, back it up.", no_args_is_help=True)
    db.command("upgrade")(db_upgrade)
    db.command("backup")(db_backup)
    app.add_typer(db, name="db")


app = local_cli.make_app()
local_cli.register(app)
register(app)


def main() -> None:
    """The ``motionlearn`` console entry point."""
    app()


if __name__ == "__main__":
    main()
