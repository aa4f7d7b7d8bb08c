"""What the ``motionlearn`` client commands share: the server and token options, the API client with its errors
turned into messages, and stored text printed without control characters (services/cli.py and
services/cli_analysis.py both use it; it imports neither)."""

from __future__ import annotations

from contextlib import contextmanager
from typing import TYPE_CHECKING, Annotated, Any, Iterator, Optional

import typer

from motionlearn.text import printable

if TYPE_CHECKING:
    from services.client import Client

DEFAULT_URL = "http://127.0.0.1:8000"
"""= services.settings.DEFAULT_URL (not imported: `motionlearn --help` loads no pydantic; a test compares)."""

ServerOpt = Annotated[str, typer.Option("--server", envvar="MOTIONLEARN_URL", help="URL of the motionlearn API")]
TokenOpt = Annotated[
    Optional[str],
    typer.Option("--token", envvar="MOTIONLEARN_API_TOKEN", help="bearer token, if the server requires one",
                 show_default=False),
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
        fail(f"cannot reach the motionlearn API at {api.url} ({exc.__class__.__name__}: {exc}); "
             "is `motionlearn serve` running? (--server / MOTIONLEARN_URL)")
    finally:
        api.close()


def when(value: str | None) -> str:
    return value.replace("T", " ")[:19] if value else "-"
