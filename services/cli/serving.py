"""The service's own commands of ``motionlearn``: ``serve`` (the embedded default: database upgrade, a local Ray,
the queue worker in a thread and the API, all in this process), ``api`` and ``worker`` (one of the two, for
deployments), ``db upgrade`` and ``db backup``; and their shared parts (settings from the options, the
store, uvicorn, the port check). ``main.register`` adds them to the app.

Heavy modules (fastapi, uvicorn, ray, sqlalchemy) are imported inside the commands, for start-up time.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer

from motionlearn import cli as local_cli
from services.cli.common import err as _err
from services.cli.common import fail as _fail

if TYPE_CHECKING:
    from services.settings import Settings

LOOPBACK = ("127.0.0.1", "localhost", "::1")

DataDirOpt = Annotated[
    Optional[Path],
    typer.Option(
        "--data-dir", help="folder of the SQLite file (default: MOTIONLEARN_DATA_DIR or ./data)", show_default=False
    ),
]
DatabaseUrlOpt = Annotated[
    Optional[str],
    typer.Option("--database-url", help="sqlite:///path/file.sqlite (overrides --data-dir)", show_default=False),
]
HostOpt = Annotated[
    Optional[str], typer.Option("--host", help="address to bind (default: 127.0.0.1)", show_default=False)
]
PortOpt = Annotated[Optional[int], typer.Option("--port", help="port (default: 8000)", show_default=False)]


def settings_from(**overrides: Any) -> Settings:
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
        err.print(
            "  [yellow]warning[/]: exposed beyond this machine without MOTIONLEARN_API_TOKEN: anyone who can "
            "reach it can submit and cancel experiments"
        )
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
                _fail(
                    f"port {port} on {host} is already in use by another program (another motionlearn "
                    f"serve?): stop it, or choose a free port with --port"
                )
            if exc.errno == errno.EACCES:
                _fail(
                    f"port {port} on {host}: permission denied (ports below 1024 need privileges): "
                    f"choose one above 1023 with --port"
                )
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

    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level=log_level,
        timeout_graceful_shutdown=5,
        timeout_keep_alive=settings.keep_alive_seconds,
    )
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


BatchRunsOpt = Annotated[
    Optional[int],
    typer.Option(
        "--batch-runs",
        min=0,
        show_default=False,
        help="runs a Ray task trains together, of any cells sharing a network rule (the same results; default "
        "MOTIONLEARN_BATCH_RUNS, else 1: a task per run; 0: compatible unfinished runs / cluster CPUs)",
    ),
]


def serve(
    host: HostOpt = None,
    port: PortOpt = None,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
    worker: Annotated[
        bool, typer.Option("--worker/--no-worker", help="run the queue worker and a local Ray in this process")
    ] = True,
    num_cpus: Annotated[
        Optional[int], typer.Option("--num-cpus", help="CPUs of the local Ray (default: all)", show_default=False)
    ] = None,
    batch_runs: BatchRunsOpt = None,
    log_level: Annotated[str, typer.Option("--log-level")] = "info",
    workers_old: Annotated[Optional[bool], typer.Option("--workers/--no-workers", hidden=True)] = None,
) -> None:
    """Run the whole service in this process: database upgrade, local Ray + queue worker, and the API."""
    worker = local_cli.renamed(worker, workers_old, "--workers/--no-workers", "--worker/--no-worker")
    settings = settings_from(
        host=host, port=port, data_dir=data_dir, database_url=database_url, ray_num_cpus=num_cpus, batch_runs=batch_runs
    )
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
            _err().print(
                f"stopping the worker: {busy} run{'s' if busy != 1 else ''} in flight go back to the queue"
                if busy
                else "stopping the worker (no run in flight)"
            )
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
    settings = settings_from(host=host, port=port, data_dir=data_dir, database_url=database_url)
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
    ray_address: Annotated[
        Optional[str],
        typer.Option(
            "--ray-address", help="join this Ray cluster (default: RAY_ADDRESS, else a local Ray)", show_default=False
        ),
    ] = None,
    num_cpus: Annotated[
        Optional[int], typer.Option("--num-cpus", help="CPUs of a local Ray (default: all)", show_default=False)
    ] = None,
    batch_runs: BatchRunsOpt = None,
    log_level: Annotated[str, typer.Option("--log-level")] = "info",
) -> None:
    """Run the queue worker only: lease queued runs and execute them on Ray until Ctrl-C / SIGTERM."""
    import signal

    settings = settings_from(
        data_dir=data_dir,
        database_url=database_url,
        ray_address=ray_address,
        ray_num_cpus=num_cpus,
        batch_runs=batch_runs,
    )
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

    settings = settings_from(data_dir=data_dir, database_url=database_url)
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

    settings = settings_from(data_dir=data_dir, database_url=database_url)
    try:
        written = migrate.backup(settings.db_url, path)
    except FileNotFoundError as exc:
        _fail(str(exc))
    typer.echo(f"backup written to {written}")
