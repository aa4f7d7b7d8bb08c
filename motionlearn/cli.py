"""The ``motionlearn`` command: local protocol runs, plus the service's commands (services/cli.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(
    help="Simulated planar robot arms learning to reach targets: run protocols locally or as a service.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def build_spec(spec_or_protocol: str, runs: Optional[int] = None, seed: Optional[int] = None,
               sets: list[str] = (), name: str | None = None):
    """The validated ExperimentSpec for a protocol name or spec file plus CLI options; exits 2 naming the field."""
    from pydantic import ValidationError

    from motionlearn.protocols.base import plan
    from motionlearn.spec import ExperimentSpec, SpecError, spec_document

    try:
        spec = ExperimentSpec.model_validate(spec_document(spec_or_protocol, runs=runs, seed=seed, sets=sets, name=name))
        plan(spec)  # validates every cell before any work starts
    except ValidationError as exc:
        err = exc.errors()[0]
        _fail(f"{'.'.join(map(str, err['loc'])) or 'spec'}: {err['msg']}")
    except SpecError as exc:
        _fail(str(exc))
    return spec


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


@app.command()
def run(
    protocol: str = typer.Argument(..., help="protocol name (see `motionlearn protocols`) or a spec .json file"),
    runs: Optional[int] = typer.Option(None, "--runs", "-n", help="repetitions per cell (default 30)"),
    seed: Optional[int] = typer.Option(None, "--seed", "-s", help="experiment seed (default 0)"),
    set_: list[str] = typer.Option([], "--set", help="override a field: key=value (e.g. haea.population=10)"),
    as_json: bool = typer.Option(False, "--json", help="print the results document as JSON"),
    out: Optional[Path] = typer.Option(None, "--out", help="write results.json and PNG figures into this folder"),
    workers: Optional[int] = typer.Option(None, "--workers", "-w", help="processes (default: one per core)"),
    batch: int = typer.Option(1, "--batch", "-b", min=0, help="runs of a cell trained together in one process "
                              "(same results, fuller SIMD lanes); 0: runs / workers"),
) -> None:
    """Run a protocol on this machine and print its mean ± std table."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from motionlearn.runner import run_experiment
    from motionlearn.tables import console, summary_table

    spec = build_spec(protocol, runs, seed, set_)
    err = Console(stderr=True)
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=err, transient=True, disable=not err.is_terminal) as bar:
        task = bar.add_task(f"{spec.protocol} runs", total=None)

        def on_run_done(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        def on_progress(done: int, total: int, info: dict) -> None:
            bar.update(task, description=f"{spec.protocol}: target {done}/{total} " + " ".join(f"{k}={v}" for k, v in info.items()))

        outcome = run_experiment(spec, workers=workers, on_run_done=on_run_done, progress=on_progress, batch=batch)
    document = results_document(outcome)
    if out is not None:
        write_outputs(outcome, document, out)
    if as_json:
        typer.echo(json.dumps(document, indent=1))
    else:
        console().print(summary_table(outcome.summary))
        err.print(f"{len(outcome.results)} runs in {outcome.wall_seconds:.1f} s")
        if out is not None:
            err.print(f"results and figures in {out}")


def results_document(outcome) -> dict:
    return {
        "spec": outcome.spec.model_dump(mode="json"),
        "cells": [{"index": c.index, "label": c.label, "params": c.overrides} for c in outcome.cells],
        "summary": outcome.summary,
        "wall_seconds": outcome.wall_seconds,
    }


def write_outputs(outcome, document: dict, out: Path) -> list[str]:
    from motionlearn.protocols import PROTOCOLS

    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(document, indent=1))
    protocol = PROTOCOLS[outcome.spec.protocol]
    if protocol.figures is None:
        return []
    return protocol.figures(outcome.summary, outcome.results, outcome.cells, out)


@app.command()
def protocols() -> None:
    """List the protocols with their cells and metrics."""
    from rich.console import Console
    from rich.table import Table

    from motionlearn.protocols import PROTOCOLS

    table = Table(title="protocols (MODEL.md section 5)")
    for col in ("name", "description", "cells", "metrics"):
        table.add_column(col)
    for p in PROTOCOLS.values():
        table.add_row(p.name, p.description, str(len(p.cells)), ", ".join(p.metrics))
    Console().print(table)


@app.command()
def schema(config: bool = typer.Option(False, "--config", help="the RunConfig schema instead of the ExperimentSpec")) -> None:
    """Print the JSON Schema of an experiment spec."""
    from motionlearn.spec import ExperimentSpec, RunConfig

    typer.echo(json.dumps((RunConfig if config else ExperimentSpec).model_json_schema(), indent=1))


def _register_service_commands() -> None:
    try:
        from services.cli import register
    except ModuleNotFoundError as exc:  # the service package is optional for the science
        if exc.name not in ("services", "services.cli"):
            raise
        return
    register(app)


_register_service_commands()


def main() -> None:
    app()


if __name__ == "__main__":
    sys.exit(main())
