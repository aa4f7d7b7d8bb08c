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
import logging
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer

from motionlearn import cli as local_cli
from motionlearn.report.tables import Column, console, fit_line, print_summary, print_table
from motionlearn.core.text import printable
from motionlearn.learning.progress import progress_words
from services.cli import analysis as cli_analysis, imports as cli_import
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
    from services.settings import Settings

TERMINAL = ("succeeded", "failed", "cancelled")
FOLLOW_WAIT_SECONDS = 30.0
FOLLOW_BAR = 20
"""Columns of the follow line's bar (beside it: runs done / total and the time elapsed, about 22 columns)."""
LOOPBACK = ("127.0.0.1", "localhost", "::1")

DataDirOpt = Annotated[
    Optional[Path],
    typer.Option("--data-dir", help="folder of the SQLite file (default: MOTIONLEARN_DATA_DIR or ./data)",
                 show_default=False),
]
DatabaseUrlOpt = Annotated[
    Optional[str],
    typer.Option("--database-url", help="sqlite:///path/file.sqlite (overrides --data-dir)", show_default=False),
]
HostOpt = Annotated[Optional[str], typer.Option("--host", help="address to bind (default: 127.0.0.1)",
                                                show_default=False)]
PortOpt = Annotated[Optional[int], typer.Option("--port", help="port (default: 8000)", show_default=False)]


def _settings(**overrides: Any) -> Settings:
    """Settings from the environment (MOTIONLEARN_*), with the options that were given on top."""
    from pydantic import ValidationError  # start-up time: pydantic only once a command runs

    from services.settings import Settings

    try:
        return Settings(**{k: v for k, v in overrides.items() if v is not None})
    except ValidationError as exc:
        _fail(str(exc), 2)


def _logging(level: str) -> None:
    """Our loggers at ``level``; other libraries' (alembic...) at warnings only."""
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("motionlearn").setLevel(level.upper())


# ------------------------------------------------------------------ running the service


def _ray_environment(settings: Settings) -> None:
    """Ray's environment for a local cluster or the one ``--ray-address`` names, before Ray is imported."""
    from services.worker import ray_env  # start-up time: the worker package only for the Ray commands

    ray_env.prepare(settings.ray_address or "")


def _open_store(settings: Settings, *, upgrade: bool):
    """The store on settings.db_url: migrated first (``serve``), or only checked to be current (``api``, ``worker``)."""
    from services.store import UnknownStore, migrate, open_store  # start-up time: SQLAlchemy and Alembic

    try:
        return open_store(settings.db_url, upgrade=upgrade)
    except (migrate.SchemaMismatch, UnknownStore) as exc:
        _fail(str(exc))


def _announce(settings: Settings, worker: str) -> None:
    err = _err()
    url = f"http://{settings.host}:{settings.port}"
    err.print(f"motionlearn API listening on [bold]{url}[/] (docs: {url}/docs)")
    if settings.host in LOOPBACK:
        err.print("  binds 127.0.0.1 by default: only this machine can connect (--host 0.0.0.0 to expose it)")
    elif not settings.api_token:
        err.print("  [yellow]warning[/]: exposed beyond this machine without MOTIONLEARN_API_TOKEN: anyone who can "
                  "reach it can submit and cancel experiments")
    err.print(f"  database: {settings.db_url}")
    err.print(f"  worker: {worker}")


def _check_port(settings: Settings) -> None:
    """Refuse a port another program listens on, before the database or Ray start (uvicorn's own bind
    would fail only after them, with a bare ``[Errno 98]``). The probe binds as uvicorn does
    (SO_REUSEADDR), so a port in TIME_WAIT after an earlier server passes as it would for uvicorn."""
    import errno
    import socket

    host, port = settings.host, settings.port
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        _fail(f"--host {host}: not an address of this machine ({exc.strerror})", 2)
    family, kind, proto, _, address = infos[0]
    with socket.socket(family, kind, proto) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(address)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                _fail(f"port {port} on {host} is already in use by another program (another motionlearn "
                      f"serve?): stop it, or choose a free port with --port")
            if exc.errno == errno.EACCES:
                _fail(f"port {port} on {host}: permission denied (ports below 1024 need privileges): "
                      f"choose one above 1023 with --port")
            _fail(f"cannot listen on {host}:{port}: {exc.strerror}")


def _freeze_heap() -> None:
    """Everything start-up made (Ray, FastAPI, pydantic, the science: ~230,000 objects the collector tracks) out of
    the collector's reach: ``gc.collect()``, then ``gc.freeze()``. A collection of the oldest generation walks every
    tracked object while holding the GIL: 130-290 ms here at start-up (2 cores under load), which would stop the event
    loop and every thread whenever one runs while serving (the collector's own thresholds, or Ray's PythonGCThread
    calling ``gc.collect()``). Frozen, it walks only what was made since."""
    import gc

    gc.collect()
    gc.freeze()


def _run_uvicorn(app: Any, settings: Settings, log_level: str) -> None:
    """Serve until Ctrl-C or SIGTERM, then return (so that the caller's clean-up runs; exit status 0). The heap of
    start-up is frozen first (``_freeze_heap``)."""
    import signal

    import uvicorn  # start-up time: the server only when one is run

    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_level=log_level,
                            timeout_graceful_shutdown=5, timeout_keep_alive=settings.keep_alive_seconds)
    # uvicorn shuts down on SIGINT/SIGTERM, then raises the signal again; SIGTERM's default action would end
    # the process there, skipping the worker's stop: make both an exception
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    _freeze_heap()
    try:
        uvicorn.Server(config).run()
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)


BatchRunsOpt = Annotated[Optional[int], typer.Option(
    "--batch-runs", min=0, show_default=False,
    help="runs a Ray task trains together, of any cells sharing a network rule (the same results; default "
         "MOTIONLEARN_BATCH_RUNS, else 1: a task per run; 0: compatible unfinished runs / cluster CPUs)")]


def serve(
    host: HostOpt = None,
    port: PortOpt = None,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
    worker: Annotated[bool, typer.Option("--worker/--no-worker",
                                         help="run the queue worker and a local Ray in this process")] = True,
    num_cpus: Annotated[Optional[int], typer.Option("--num-cpus", help="CPUs of the local Ray (default: all)",
                                                    show_default=False)] = None,
    batch_runs: BatchRunsOpt = None,
    log_level: Annotated[str, typer.Option("--log-level")] = "info",
    workers_old: Annotated[Optional[bool], typer.Option("--workers/--no-workers", hidden=True)] = None,
) -> None:
    """Run the whole service in this process: database upgrade, local Ray + queue worker, and the API."""
    worker = local_cli.renamed(worker, workers_old, "--workers/--no-workers", "--worker/--no-worker")
    settings = _settings(host=host, port=port, data_dir=data_dir, database_url=database_url, ray_num_cpus=num_cpus,
                         batch_runs=batch_runs)
    _check_port(settings)
    _logging(log_level)
    store = _open_store(settings, upgrade=True)
    stop = thread = queue_worker = None
    started_ray = False
    if worker:
        _ray_environment(settings)
        import ray  # start-up time: Ray and the worker only when they run here

        from services.worker.queue_worker import QueueWorker
        from services.worker.ray_runner import RayConnectError

        started_ray = not ray.is_initialized()
        try:
            queue_worker = QueueWorker(store, settings)
            thread, stop = queue_worker.start_in_thread()  # connects Ray here, in the main thread
        except RayConnectError as exc:
            store.close()
            _fail(str(exc))
        where = settings.ray_address or f"local Ray, {int(ray.cluster_resources().get('CPU', 0))} CPUs"
        where += "" if settings.ray_address else " (its ports on 127.0.0.1 only)"
    else:
        where = "none in this process (--no-worker): run `motionlearn worker` against the same database"
    from services.api.app import create_app  # start-up time: FastAPI only when the API runs

    _announce(settings, where)
    try:
        _run_uvicorn(create_app(settings, store), settings, log_level)
    finally:
        if stop is not None:
            busy = queue_worker.in_flight
            _err().print(f"stopping the worker: {busy} run{'s' if busy != 1 else ''} in flight go back to the queue"
                         if busy else "stopping the worker (no run in flight)")
            stop.set()
            thread.join(timeout=60)
        if started_ray:
            import ray  # loaded above already

            ray.shutdown()
        store.close()


def api(
    host: HostOpt = None,
    port: PortOpt = None,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
    log_level: Annotated[str, typer.Option("--log-level")] = "info",
) -> None:
    """Run the API only (the database must be at the current schema: `motionlearn db upgrade`)."""
    settings = _settings(host=host, port=port, data_dir=data_dir, database_url=database_url)
    _check_port(settings)
    _logging(log_level)
    store = _open_store(settings, upgrade=False)
    from services.api.app import create_app  # start-up time, as in serve

    _announce(settings, "not in this process: run `motionlearn worker` against the same database")
    try:
        _run_uvicorn(create_app(settings, store), settings, log_level)
    finally:
        store.close()


def worker(
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
    ray_address: Annotated[Optional[str], typer.Option("--ray-address", help="join this Ray cluster "
                           "(default: RAY_ADDRESS, else a local Ray)", show_default=False)] = None,
    num_cpus: Annotated[Optional[int], typer.Option("--num-cpus", help="CPUs of a local Ray (default: all)",
                                                    show_default=False)] = None,
    batch_runs: BatchRunsOpt = None,
    log_level: Annotated[str, typer.Option("--log-level")] = "info",
) -> None:
    """Run the queue worker only: lease queued runs and execute them on Ray until Ctrl-C / SIGTERM."""
    import signal

    settings = _settings(data_dir=data_dir, database_url=database_url, ray_address=ray_address,
                         ray_num_cpus=num_cpus, batch_runs=batch_runs)
    _ray_environment(settings)
    # start-up time: Ray only when the worker runs (and after its environment is arranged)
    from services.worker.queue_worker import QueueWorker
    from services.worker.ray_runner import RayConnectError, connect

    _logging(log_level)
    store = _open_store(settings, upgrade=False)
    queue_worker = QueueWorker(store, settings)
    stop = threading.Event()
    try:
        connect(settings)  # before our handlers: ray.init installs a SIGTERM handler of its own
    except RayConnectError as exc:
        store.close()
        _fail(str(exc))

    def _on_signal(signum: int, _frame: Any) -> None:
        _err().print("stopping: runs in flight go back to the queue")
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_signal)
    _err().print(f"motionlearn worker {queue_worker.owner} on {settings.db_url}")
    try:
        queue_worker.run_forever(stop)
    finally:
        store.close()
    _err().print(f"worker stopped ({queue_worker.completed} runs completed)")


def db_upgrade(data_dir: DataDirOpt = None, database_url: DatabaseUrlOpt = None) -> None:
    """Create the database (and its folder) if needed and migrate it to the current schema."""
    from services.store import migrate  # start-up time: SQLAlchemy and Alembic

    settings = _settings(data_dir=data_dir, database_url=database_url)
    try:
        revision = migrate.upgrade(settings.db_url)
    except migrate.SchemaMismatch as exc:
        _fail(str(exc))
    typer.echo(f"database {settings.db_url} at revision {revision}")


def db_backup(
    path: Annotated[Path, typer.Argument(help="the copy to write")],
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """Write a consistent copy of the live database (the service may keep running)."""
    from services.store import migrate  # start-up time: SQLAlchemy and Alembic

    settings = _settings(data_dir=data_dir, database_url=database_url)
    try:
        written = migrate.backup(settings.db_url, path)
    except FileNotFoundError as exc:
        _fail(str(exc))
    typer.echo(f"backup written to {written}")


# ------------------------------------------------------------------ clients of the API


def _spec_document(spec_or_protocol: str, runs: int | None, seed: int | None, sets: list[str],
                   name: str | None, sweeps: list[str] = ()) -> dict[str, Any]:
    """The POST /experiments body (the server validates it)."""
    from motionlearn.core.spec import SpecError, spec_document  # start-up time, as in _settings

    try:
        return spec_document(spec_or_protocol, runs=runs, seed=seed, sets=sets, name=name, sweeps=sweeps)
    except SpecError as exc:
        _fail(str(exc), 2)


def _warn_before_submit(document: dict[str, Any], yes: bool) -> None:
    """The local plan's warnings (``motionlearn.study.experiment.plan_warnings``) before the server does any work.

    A spec this process cannot plan (a plug-in only the server has) is left to the server to judge."""
    # start-up time, as in _settings
    from motionlearn.study.experiment import plan
    from motionlearn.core.spec import ExperimentSpec, SpecError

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
    parts = [(f"{info['status']}: {p['runs_done']}/{p['runs_total']} runs", 5),
             (f" ({p['runs_succeeded']} succeeded, {p['runs_failed']} failed, {p['runs_running']} running)", 1)]
    words = running_words(p.get("running") or {})
    if words:
        parts.append((" · in the running runs: " + words, 0))
    etas: list[str] = []
    if info["status"] not in TERMINAL and p.get("work_fraction"):
        parts.append((f" · {p['work_fraction']:.0%} of the work done", 2))
        if p.get("eta"):
            when = _when(p["eta"])
            etas = [f", finishing about {when[:16]} UTC at this pace", f", finishing about {when[11:16]} UTC",
                    f", ETA {when[11:16]} UTC"]
    for eta in etas or [""]:   # the longest form of the ETA that fits beside the runs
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

    with Progress(TextColumn("{task.description}"), BarColumn(bar_width=FOLLOW_BAR), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=err, disable=not err.is_terminal) as bar:
        task = bar.add_task("", total=info["progress"]["runs_total"])
        while True:
            text = _progress_text(info)
            # on a terminal the line shares the width with the bar, the runs and the time: fitted, the ETA kept
            bar.update(task, description=_text(_progress_text(info, max(20, err.width - FOLLOW_BAR - 22))),
                       completed=info["progress"]["runs_done"])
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
    runs: Annotated[Optional[int], typer.Option("--runs", "-n", help="repetitions per cell", show_default=False)] = None,
    seed: Annotated[Optional[int], typer.Option("--seed", "-s", help="experiment seed", show_default=False)] = None,
    set_: Annotated[list[str], typer.Option("--set", help="override a field: key=value (repeatable)")] = [],
    sweep: Annotated[list[str], typer.Option("--sweep", help="vary a field over values, one cell each: "
                                             "key=v1,v2,... (repeatable: the grid of all combinations)")] = [],
    yes: Annotated[bool, typer.Option("--yes", "-y", help="submit without asking when the plan has warnings")] = False,
    name: Annotated[Optional[str], typer.Option("--name", help="a name for the experiment", show_default=False)] = None,
    follow_: Annotated[bool, typer.Option("--follow", "-f", help="show progress until it finishes, then the "
                                          "results; exit 1 if it failed or was cancelled")] = False,
    idempotency_key: Annotated[Optional[str], typer.Option("--idempotency-key", help="resubmitting with the same "
                               "key returns the same experiment (default: a fresh one)", show_default=False)] = None,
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
            _err().print(_text(f"{created['status']}: follow it with `motionlearn status {created['id']}`"),
                         highlight=False)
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
    follow_: Annotated[bool, typer.Option("--follow", "-f", help="re-attach: show progress until it finishes "
                                          "(Ctrl-C leaves it running), then its status; exit 1 if it failed or "
                                          "was cancelled")] = False,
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
                _err().print(f"stopped following; the experiment goes on (`motionlearn status {experiment_id} "
                             "--follow` re-attaches)", highlight=False)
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
    console().print(grid)   # piped: 200 columns, not Rich's 80 (the status line whole)


def runs_(
    experiment_id: ExperimentIdArg,
    status_: Annotated[Optional[str], typer.Option("--status", help="only runs of this status", show_default=False)] = None,
    cell: Annotated[Optional[int], typer.Option("--cell", min=0, help="only this cell's runs", show_default=False)] = None,
    limit: Annotated[int, typer.Option("--limit", min=1, max=1000, help="runs per page")] = 50,
    cursor: Annotated[Optional[str], typer.Option("--cursor", help="the page after this cursor (printed under "
                                                  "the previous page)", show_default=False)] = None,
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
    columns = [Column(name, "right" if name in ("cell", "run", "attempt", "seconds") else "left",
                      optional=name == "owner") for name in ("id", "cell", "run", "status", "attempt", "owner", "seconds")]
    rows = [[run["id"], str(run["cell_index"]), str(run["run_index"]), run["status"],
             f"{run['attempt']}/{run['max_attempts']}", run["owner"] or "-",
             "-" if run["wall_seconds"] is None else f"{run['wall_seconds']:.1f}"] for run in page["items"]]
    print_table(columns, rows, title=f"runs of {experiment_id}" + (f" after {cursor}" if cursor else ""))
    if page["next_cursor"]:
        _err().print(_text(f"more: motionlearn runs {experiment_id} --cursor {page['next_cursor']}"
                           + (f" --limit {limit}" if limit != 50 else "")), highlight=False)


def results(
    experiment_id: ExperimentIdArg,
    format_: Annotated[str, typer.Option("--format", help="table, json or csv")] = "table",
    per_target: Annotated[bool, typer.Option("--per-target", help="after the per-cell table, one row per cell and "
                                             "target (protocols whose runs have targets)")] = False,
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
            typer.echo("\r\n".join(printable(line) for line in client.results_csv(experiment_id).split("\r\n")),
                       nl=False)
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
    typer.echo(_text(f"{experiment_id}: {info['status']} ({p['runs_cancelled']} runs cancelled, "
                     f"{p['runs_succeeded']} had succeeded)").plain)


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
    keep: Annotated[Optional[bool], typer.Option("--keep/--no-keep", show_default=False,
                                                 help="keep the service running afterwards (dashboard at its URL) "
                                                      "until Ctrl-C (default: when run from a terminal)")] = None,
    runs: Annotated[Optional[int], typer.Option("--runs", "-n", help="repetitions (default 4)",
                                                show_default=False)] = None,
    set_: Annotated[list[str], typer.Option("--set", help="override a field of the demo: key=value")] = [],
) -> None:
    """Start the embedded service, submit the demo experiment, follow it and print its table.

    Re-running reuses the finished experiment (same idempotency key) instead of computing it again.
    """
    import hashlib
    import sys
    import time

    from motionlearn.core.spec import SpecError, parse_set_args  # start-up time: pydantic, httpx
    from services.serve_process import ServeError, serve_process

    settings = _settings(data_dir=data_dir)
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
        with serve_process(Path.cwd(), data_dir=settings.data_dir, log=None, port=port, num_cpus=None, inherit_env=True,
                           stop_timeout=60) as server, _client(server.url, settings.api_token) as client:
            created = client.submit(document, idempotency_key=key)
            link = f"{server.url}/ui#/experiments/{created['id']}"
            err.print(f"experiment {created['id']}: {document['name']} ({document['runs']} runs); "
                      f"dashboard: {link}", highlight=False)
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
        err.print(f"to see it again in the dashboard: motionlearn serve --data-dir {printable(str(settings.data_dir))}, "
                  f"then open http://127.0.0.1:8000/ui#/experiments/{created['id']}", highlight=False, markup=False)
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
    for name, fn in (("demo", demo), ("serve", serve), ("api", api), ("worker", worker), ("submit", submit), ("status", status),
                     ("runs", runs_), ("results", results), ("weights", weights), ("cancel", cancel)):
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
