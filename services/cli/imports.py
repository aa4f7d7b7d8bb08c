"""``motionlearn import REPORT_DIR [--data-dir DIR | --server URL]``: a committed report's experiments into the
user's store, so that ``list``, ``results``, ``compare`` and the dashboard see them (services/api/importing.py).

Into a data dir (the default: MOTIONLEARN_DATA_DIR or ./data, the folder ``motionlearn serve`` uses) the SQLite
file is opened (created and migrated if new, as ``serve`` does) and written directly; into a running service
(``--server``) each experiment is POSTed to ``/experiments/import`` (a write: the token, if the server has one).
Both paths check and store an experiment with the same code (``services.api.importing.prepare``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from services.cli.common import TokenOpt, fail


def _into_data_dir(
    report: Path, documents: list[Any], data_dir: Path | None, database_url: str | None
) -> list[tuple[Any, Any, bool]]:
    from pydantic import ValidationError  # start-up time: the store's side only when a data dir is written

    from services.api.importing import ImportProblem, prepare
    from services.settings import Settings
    from services.store import UnknownStore, migrate, open_store

    if data_dir is not None and data_dir.exists() and not data_dir.is_dir():
        fail(f"--data-dir {data_dir}: a file, not a folder", 2)
    prepared = []
    for doc in documents:  # every experiment checked before anything is written
        try:
            prepared.append(prepare(doc))
        except ImportProblem as exc:
            fail(f"{report / doc.file} ({doc.entry}): {exc}", 2)
    try:
        settings = Settings(
            **{k: v for k, v in {"data_dir": data_dir, "database_url": database_url}.items() if v is not None}
        )
        store = open_store(settings.db_url, upgrade=True)
    except (ValidationError, migrate.SchemaMismatch, UnknownStore, OSError, ValueError) as exc:
        fail(f"cannot open the store ({exc.__class__.__name__}: {exc})".splitlines()[0], 2)
    try:
        return [(doc, *store.import_experiment(p)) for doc, p in zip(documents, prepared)]
    finally:
        store.close()


def _into_server(report: Path, documents: list[Any], server: str, token: str | None) -> list[tuple[Any, Any, bool]]:
    import httpx  # start-up time: the client only when a server is named

    from motionlearn.core.results import json_finite
    from services.client import ApiError, Client, format_detail

    done = []
    with Client(server, token) as client:
        for doc in documents:
            try:
                response = client._check(
                    client.http.post("/experiments/import", json=json_finite(doc.model_dump(mode="json")))
                )
            except ApiError as exc:
                kept = f" ({len(done)} imported before it are kept; importing again adds nothing)" if done else ""
                fail(
                    f"{report / doc.file} ({doc.entry}): {format_detail(exc.detail)}{kept}",
                    2 if exc.status_code in (413, 422) else 1,
                )
            except httpx.TransportError as exc:
                fail(f"cannot reach the motionlearn API at {server} ({exc.__class__.__name__}: {exc})")
            body = response.json()
            done.append((doc, body, bool(body["created"])))
    return done


def import_(
    report: Annotated[
        Path,
        typer.Argument(
            help="a report's folder (results.json of `motionlearn reproduce`, or "
            "finished.json of `motionlearn ablate`), e.g. reports/2026-12-24-faithful",
            show_default=False,
        ),
    ],
    data_dir: Annotated[
        Optional[Path],
        typer.Option(
            "--data-dir",
            show_default=False,
            help="the service's data folder to write into (default: MOTIONLEARN_DATA_DIR or ./data)",
        ),
    ] = None,
    database_url: Annotated[
        Optional[str],
        typer.Option("--database-url", show_default=False, help="sqlite:///path/file.sqlite (overrides --data-dir)"),
    ] = None,
    server: Annotated[
        Optional[str],
        typer.Option(
            "--server",
            show_default=False,
            help="URL of a running motionlearn API to import into instead (POST /experiments/import)",
        ),
    ] = None,
    token: TokenOpt = None,
) -> None:
    """Import a committed report's experiments into a store: list, results, compare and the dashboard see them.

    Each succeeded experiment of the report becomes a succeeded experiment with its runs' metrics, tagged
    report:<folder> and imported. Importing again adds nothing; existing experiments are never changed.
    """
    from services.api.importing import ImportProblem, report_documents, report_tag  # start-up time: the science

    if server and (data_dir is not None or database_url):
        fail("give --server or --data-dir/--database-url, not both", 2)
    try:
        documents = report_documents(report)
    except ImportProblem as exc:
        fail(str(exc), 2)
    if not documents:
        fail(f"{report}: no succeeded experiment to import", 2)
    done = (
        _into_server(report, documents, server, token)
        if server
        else _into_data_dir(report, documents, data_dir, database_url)
    )
    for doc, info, created in done:
        ident = info["id"] if isinstance(info, dict) else info.id
        typer.echo(f"{doc.entry}\t{ident}\t{'imported' if created else 'already there'}")
    added = sum(1 for *_, created in done if created)
    tag = report_tag(documents[0].report)
    where = server or f"motionlearn serve{'' if data_dir is None else f' --data-dir {data_dir}'}"
    typer.echo(
        f"{added} experiment(s) imported, {len(done) - added} already there; "
        f"see them with `motionlearn list --tag {tag}` ({where})",
        err=True,
    )
