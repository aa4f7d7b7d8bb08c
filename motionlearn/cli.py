"""The science's own commands: run a protocol on this machine, list the protocols, print the spec schema.

``python -m motionlearn`` (or ``python -m motionlearn.cli``) is this app alone; the
installed ``motionlearn`` command (``services.cli.main:main``) adds the service's
commands (serve, submit, reproduce...) to the same ones (``register``). Nothing here
imports the service. Plug-in protocols listed in ``MOTIONLEARN_EXTRA_PROTOCOLS`` are
loaded before a command runs.

One flag vocabulary across commands: ``--num-cpus`` (processes or CPUs used at once),
``--batch-runs`` (runs of a cell trained together); the older ``--workers`` / ``-w``
and ``--batch`` / ``-b`` still work, hidden, with a deprecation note.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer
from typer.core import TyperOption

from motionlearn.core.glossary import describe, legend_lines
from motionlearn.study.plugins import load_plugins
from motionlearn.report.tables import fit_line
from motionlearn.core.text import printable
from motionlearn.learning.progress import progress_words
from motionlearn.study.progress import local_progress

HELP = "Simulated planar robot arms learning to reach targets: run protocols locally or as a service."


def _show_flags_as_flags() -> None:
    """Typer 0.29 prints ``<bool>`` beside every flag (``--json <bool>``), as if it took a value: show none."""
    if getattr(TyperOption.display_type_rich, "_flags_plain", False):
        return
    original = TyperOption.display_type_rich

    def display_type_rich(self, ctx):
        return None if self.is_flag else original(self, ctx)

    display_type_rich._flags_plain = True
    TyperOption.display_type_rich = display_type_rich


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as package_version

    try:
        return package_version("motionlearn")
    except PackageNotFoundError:  # a source tree that was never installed
        return "unknown"


def _on_version(value: bool) -> None:
    if value:
        typer.echo(f"motionlearn {version()}")
        raise typer.Exit()


def _callback(
    show_version: bool = typer.Option(
        False, "--version", is_eager=True, callback=_on_version, help="print the version and exit"
    ),
) -> None:
    load_plugins()  # MOTIONLEARN_EXTRA_PROTOCOLS, before any command


def make_app(help: str = HELP) -> typer.Typer:
    _show_flags_as_flags()
    return typer.Typer(
        help=help, no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False, callback=_callback
    )


def deprecated(old: str, new: str) -> None:
    """The note printed when an old spelling of a flag is used."""
    typer.echo(f"note: {old} is deprecated; use {new}", err=True)


def renamed(value, old_value, old: str, new: str):
    """``value`` of the flag ``new``, or the value given with its deprecated spelling ``old`` (with a note)."""
    if old_value is None:
        return value
    deprecated(old, new)
    return old_value


def build_spec(
    spec_or_protocol: str,
    runs: Optional[int] = None,
    seed: Optional[int] = None,
    sets: list[str] = (),
    name: str | None = None,
    sweeps: list[str] = (),
):
    """The validated ExperimentSpec for a protocol name or spec file plus CLI options; exits 2 naming the field."""
    # start-up time (here and in the commands below): `motionlearn --help` loads neither pydantic nor the protocols
    from pydantic import ValidationError

    from motionlearn.study.experiment import plan
    from motionlearn.core.spec import ExperimentSpec
    from motionlearn.core.paths import SpecError, spec_document

    try:
        spec = ExperimentSpec.model_validate(
            spec_document(spec_or_protocol, runs=runs, seed=seed, sets=sets, name=name, sweeps=sweeps)
        )
        plan(spec)  # validates every cell before any work starts
    except ValidationError as exc:
        err = exc.errors()[0]
        _fail(f"{'.'.join(map(str, err['loc'])) or 'spec'}: {err['msg']}")
    except SpecError as exc:
        _fail(str(exc))
    return spec


def confirm_plan(spec, yes: bool) -> None:
    """Print ``plan_warnings`` before any work; on a terminal, ask to go on unless ``--yes``."""
    from motionlearn.study.experiment import plan_warnings  # start-up time, as in build_spec

    notes = plan_warnings(spec)
    for note in notes:
        typer.echo(f"warning: {printable(note)}", err=True)
    if notes and not yes and sys.stdin.isatty() and sys.stderr.isatty():
        if not typer.confirm("go on?", default=False, err=True):
            raise typer.Exit(1)


def metric_legend(metrics) -> str:
    """The glossary lines of a table's metrics, for under it."""
    return "\n".join("  " + line for line in legend_lines(metrics))


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def run(
    protocol: str = typer.Argument(..., help="protocol name (see `motionlearn protocols`) or a spec .json file"),
    runs: Optional[int] = typer.Option(None, "--runs", "-n", help="repetitions per cell (default 30)"),
    seed: Optional[int] = typer.Option(None, "--seed", "-s", help="experiment seed (default 0)"),
    set_: list[str] = typer.Option([], "--set", help="override a field: key=value (e.g. haea.population=10)"),
    sweep: list[str] = typer.Option(
        [],
        "--sweep",
        help="vary a field over values, one cell each: key=v1,v2,... (repeatable: the grid of all combinations)",
    ),
    yes: bool = typer.Option(False, "--yes", "-y", help="go on without asking when the plan has warnings"),
    as_json: bool = typer.Option(False, "--json", help="print the results document as JSON"),
    out: Optional[Path] = typer.Option(None, "--out", help="write results.json and PNG figures into this folder"),
    num_cpus: Optional[int] = typer.Option(
        None, "--num-cpus", min=1, help="processes (default: one per core)", show_default=False
    ),
    batch_runs: int = typer.Option(
        1,
        "--batch-runs",
        min=0,
        help="runs of a cell trained together in one process (same results, fuller SIMD lanes); 0: runs / processes",
    ),
    workers: Optional[int] = typer.Option(None, "--workers", "-w", min=1, hidden=True),
    batch: Optional[int] = typer.Option(None, "--batch", "-b", min=0, hidden=True),
    per_target: bool = typer.Option(
        False,
        "--per-target",
        help="after the per-cell table, one row per cell and target (protocols whose runs have targets)",
    ),
) -> None:
    """Run a protocol on this machine and print its mean ± std table (one line per cell)."""
    # start-up time: rich's widgets, the process pool and the trainer only once a run is asked for
    import time

    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from motionlearn.study.runner import run_experiment
    from motionlearn.report.tables import console, print_summary

    num_cpus = renamed(num_cpus, workers, "--workers", "--num-cpus")
    batch_runs = renamed(batch_runs, batch, "--batch", "--batch-runs")
    spec = build_spec(protocol, runs, seed, set_, sweeps=sweep)
    confirm_plan(spec, yes)
    err = Console(stderr=True)
    tracker = local_progress(spec)
    shown = {"line": "", "runs": -1, "at": 0.0}
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(bar_width=BAR_WIDTH),
        TimeElapsedColumn(),
        console=err,
        transient=True,
        disable=not err.is_terminal,
    ) as bar:
        task = bar.add_task(f"{spec.protocol}: {tracker.words(time.time())}", total=1.0)

        def show(detail: str = "") -> None:
            parts = [*tracker.parts(time.time()), *(((detail, 0),) if detail else ())]
            label = f"{spec.protocol}: "
            if err.is_terminal:  # the bar and the elapsed time beside it: the time to go is dropped last
                line = label + fit_line(parts, err.width - BAR_WIDTH - 12 - len(label))
                bar.update(task, description=line, completed=tracker.fraction)
                return
            line = label + fit_line(parts, None)  # logs and pipes: a line when a run ends, else one per 10 s
            runs_now = tracker.runs_done
            if line != shown["line"] and (runs_now != shown["runs"] or time.monotonic() - shown["at"] > 10):
                err.print(line, markup=False, highlight=False)
                shown.update(line=line, runs=runs_now, at=time.monotonic())

        def on_run_progress(cell: int, run: int, info: dict) -> None:
            tracker.update(cell, run, info)
            words = (
                ""
                if info.get("finished")
                else (
                    f"target {info.get('done')}/{info.get('total')} "
                    + progress_words({k: v for k, v in info.items() if k not in ("done", "total")})
                ).strip()
            )
            show(words if (num_cpus or 2) == 1 else "")

        outcome = run_experiment(spec, workers=num_cpus, on_run_progress=on_run_progress, batch=batch_runs)
    document = results_document(outcome)
    if out is not None:
        write_outputs(outcome, document, out)
    if as_json:
        typer.echo(json.dumps(document, indent=1))
    else:
        print_summary(outcome.summary, per_target=per_target)
        console().print(metric_legend(outcome.summary["metrics"]), markup=False, highlight=False)
        err.print(f"{len(outcome.results)} runs in {outcome.wall_seconds:.1f} s")
        if out is not None:
            err.print(f"results and figures in {out}")


BAR_WIDTH = 20
"""Columns of a local run's progress bar (its line takes the rest of the width, ``fit_line``)."""


def results_document(outcome) -> dict:
    return {
        "spec": outcome.spec.model_dump(mode="json"),
        "cells": [{"index": c.index, "label": c.label, "params": c.overrides} for c in outcome.cells],
        "summary": outcome.summary,
        "wall_seconds": outcome.wall_seconds,
    }


def write_outputs(outcome, document: dict, out: Path) -> list[str]:
    from motionlearn.study.protocols.registry import get_protocol  # start-up time, as in build_spec

    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(document, indent=1))
    protocol = get_protocol(outcome.spec.protocol)
    if protocol.figures is None:
        return []
    return protocol.figures(outcome.summary, outcome.results, outcome.cells, out)


def protocol_document(p) -> dict:
    """A protocol as JSON: what ``protocols --json`` and ``GET /protocols/{name}`` say of it."""
    return {
        "name": p.name,
        "description": p.description,
        "cells": list(p.cells),
        "axes": list(p.axes),
        "metrics": describe(p.metrics),
        "deterministic": p.deterministic,
        "family": p.family,
    }


def protocols(
    as_json: bool = typer.Option(False, "--json", help="print the protocols as JSON, metrics defined"),
) -> None:
    """List the protocols with their cells and metrics (each metric's meaning and unit below the table)."""
    from motionlearn.study.protocols.registry import PROTOCOLS  # start-up time, as in build_spec

    if as_json:
        typer.echo(json.dumps([protocol_document(p) for p in PROTOCOLS.values()], indent=1))
        return
    from motionlearn.report.tables import (
        Column,
        console,
        print_table,
    )  # start-up time: rich only when a table is printed

    metrics: dict[str, None] = {}
    for p in PROTOCOLS.values():
        metrics.update(dict.fromkeys(p.metrics))
    print_table(
        [Column("name"), Column("description"), Column("cells", "right"), Column("metrics")],
        [[p.name, p.description, str(len(p.cells)), ", ".join(p.metrics)] for p in PROTOCOLS.values()],
        title="protocols (MODEL.md section 5)",
    )
    out = console()
    out.print("metrics (unit; which way is better):", markup=False, highlight=False)
    out.print(metric_legend(metrics), markup=False, highlight=False)
    out.print(
        "mu: the source's measure unit of length (its simulator's pixel; a link is 80 mu)",
        markup=False,
        highlight=False,
    )


def schema(
    config: bool = typer.Option(False, "--config", help="the JSON Schema of the run config (every field, nested)"),
    keys: bool = typer.Option(False, "--keys", help="one line per --set key: type, default, limits"),
) -> None:
    """Print the JSON Schema of an experiment spec, of the run config (--config), or the --set keys (--keys)."""
    # start-up time, as in build_spec
    from motionlearn.core.spec import ExperimentSpec, RunConfig
    from motionlearn.core.speckeys import key_lines

    if keys:
        typer.echo("\n".join(key_lines()))
        return
    typer.echo(json.dumps((RunConfig if config else ExperimentSpec).model_json_schema(), indent=1))


def figures(
    report: Path = typer.Argument(
        ..., help="a report's folder (REPORT.md, results.json), e.g. reports/2026-12-19-faithful"
    ),
    out: Optional[Path] = typer.Option(
        None,
        "--out",
        "-o",
        help="folder for figures/<protocol>/ (default: the report's own, same file names)",
        show_default=False,
    ),
    protocol: list[str] = typer.Option([], "--protocol", "-p", help="only these protocols (repeatable)"),
) -> None:
    """Draw a report's figures again from its results.json (the ones its tables suffice for).

    Figures of the runs' histories and records (thresholds, convergence, step responses, distance
    histograms, arms) need the runs: `motionlearn reproduce --out DIR --redraw` with the report's data.
    """
    from motionlearn.report.study_report import redraw_figures  # start-up time: matplotlib only when figures are drawn

    if not (report / "results.json").is_file():
        _fail(f"{printable(str(report))}: no results.json there (a folder `motionlearn reproduce --out` wrote)")
    try:
        done = redraw_figures(report, out, protocol or None)
    except ValueError as exc:
        _fail(printable(str(exc)))
    if protocol and not done:
        _fail(f"--protocol {printable(', '.join(protocol))}: not in {printable(str(report / 'results.json'))}")
    for name, info in done.items():
        drawn = info["drawn"]
        typer.echo(
            f"{name}: "
            + (f"{len(drawn)} figure(s): {', '.join(drawn)}" if drawn else f"nothing drawn ({info['skipped']})")
        )


def register(app: typer.Typer) -> None:
    """Add the local commands to a Typer app (this module's own, or the service's ``motionlearn``)."""
    app.command("run")(run)
    app.command("protocols")(protocols)
    app.command("schema")(schema)
    app.command("figures")(figures)


app = make_app()
register(app)


def main() -> None:
    app()


if __name__ == "__main__":
    sys.exit(main())
