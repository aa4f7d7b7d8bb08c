"""What the ``motionlearn`` client commands share: the server and token options, the API client with its errors
turned into messages, and stored text printed without control characters (services/cli/main.py and
services/cli/analysis.py both use it; it imports neither)."""

from __future__ import annotations

from contextlib import contextmanager
from typing import TYPE_CHECKING, Annotated, Any, Iterator, Optional

import typer

from motionlearn.core.text import printable
from services.ids import BadId, experiment_id, run_id

if TYPE_CHECKING:
    from services.client import Client

DEFAULT_URL = "http://127.0.0.1:8000"
"""= services.settings.DEFAULT_URL (not imported: `motionlearn --help` loads no pydantic; a test compares)."""

ServerOpt = Annotated[str, typer.Option("--server", envvar="MOTIONLEARN_URL", help="URL of the motionlearn API")]
TokenOpt = Annotated[
    Optional[str],
    typer.Option(
        "--token", envvar="MOTIONLEARN_API_TOKEN", help="bearer token, if the server requires one", show_default=False
    ),
]


def _checked(parse, argument: str):
    """A Typer callback turning an id argument into the id (services.ids: an id, upper case, or a pasted URL),
    before any request; anything else ends the command: one line naming the argument, exit 2."""

    def callback(value: Any) -> Any:
        try:
            return [parse(v) for v in value] if isinstance(value, (list, tuple)) else parse(value)
        except BadId as exc:
            fail(f"{argument} {exc}", 2)

    return callback


ID_HELP = "experiment id (12 hexadecimal digits), or its dashboard / API URL"
ExperimentIdArg = Annotated[
    str, typer.Argument(help=ID_HELP, metavar="EXPERIMENT_ID", callback=_checked(experiment_id, "EXPERIMENT_ID"))
]
ExperimentIdsArg = Annotated[
    list[str],
    typer.Argument(
        help="2 to 10 experiment ids (or their URLs); the first is the baseline",
        metavar="EXPERIMENT_IDS...",
        callback=_checked(experiment_id, "EXPERIMENT_IDS"),
    ),
]
SomeExperimentIdsArg = Annotated[
    list[str],
    typer.Argument(
        help="1 to 10 experiment ids (or their URLs)",
        metavar="EXPERIMENT_IDS...",
        callback=_checked(experiment_id, "EXPERIMENT_IDS"),
    ),
]
RunIdArg = Annotated[
    str,
    typer.Argument(
        help="run id (see `motionlearn runs ID`), or its dashboard / API URL",
        metavar="RUN_ID",
        callback=_checked(run_id, "RUN_ID"),
    ),
]


def fail(message: str, code: int = 1) -> None:
    typer.echo(f"error: {printable(message, lines=True)}", err=True)
    raise typer.Exit(code)


def text(value: Any, *, lines: bool = False):
    """Stored text (names, errors, ids from the server) as a Rich Text: no markup, no control character."""
    from rich.text import Text  # start-up time: rich once something is printed

    return Text(printable("" if value is None else value, lines=lines))


def err():
    from rich.console import Console  # start-up time, as in text

    return Console(stderr=True, soft_wrap=True)


@contextmanager
def client(server: str, token: str | None) -> Iterator[Client]:
    """A Client; API errors and unreachable servers end the command with a message (exit 2 for a 422, else 1)."""
    # start-up time: httpx only for the client commands
    import httpx

    from services.client import ApiError, Client, format_detail

    api = Client(server, token)
    try:
        yield api
    except ApiError as exc:
        fail(format_detail(exc.detail), 2 if exc.status_code == 422 else 1)
    except httpx.TransportError as exc:
        fail(
            f"cannot reach the motionlearn API at {api.url} ({exc.__class__.__name__}: {exc}); "
            "is `motionlearn serve` running? (--server / MOTIONLEARN_URL)"
        )
    finally:
        api.close()


def when(value: str | None) -> str:
    return value.replace("T", " ")[:19] if value else "-"
