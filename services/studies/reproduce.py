"""``motionlearn reproduce``: the whole source study (MODEL.md section 5) in one command.

Every protocol of ``motionlearn.study.protocols.PROTOCOLS`` (the table's order) runs at the
source's parameters (``--set`` overrides apply to every protocol, for reduced runs)
with ``--runs`` repetitions, or 1 for the deterministic ones (step-response,
pareto-front), through the service at ``--server``, or else through an embedded one
(``motionlearn serve`` in a subprocess on a free loopback port, its SQLite file in
``OUT/data``, its log in ``OUT/serve.log``).

The experiments run one after the other (so that each one's wall time, from the API's
``created_at`` to its ``finished_at``, is its own); one Rich progress bar counts the
runs done over all of them and shows the current protocol and its in-run progress.

Resumable: each experiment is submitted with the idempotency key
``reproduce-<sha256 of its canonical spec JSON>``, so running the same command again
(same ``--out`` for the embedded service, or the same ``--server``) gets the same
experiments back: finished ones are not recomputed, interrupted ones continue
(an embedded service stopped by Ctrl-C hands its runs in flight back to the queue,
with their checkpoints). ``--retry-failed`` resubmits an experiment that failed or
was cancelled under the next key of a chain (``...-retry1``, ``...-retry2``), and
walks the same chain again on later invocations.

Then every run's result is fetched (``GET /runs/{id}``, plus each artifact, e.g. the
nn runs' weights, verified by sha256), rebuilt as ``RunResult`` objects, and
``motionlearn.report.study_report`` writes ``OUT/REPORT.md``, ``OUT/results.json`` and the
protocols' own figures in ``OUT/figures/<protocol>/``.

httpx (the client) is imported inside the functions: ``motionlearn --help`` stays fast.
"""

from __future__ import annotations

import json
import shlex
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer

from motionlearn.cli import renamed
from services.studies.driver import (
    DATA_DIR_HELP,
    SERVICE_PACKAGES,
    Finished,
    StudyError,
    backend_batch,
    checked_out,
    open_backend,
    planned_runs,
    study_errors,
)

if TYPE_CHECKING:
    from motionlearn.core.spec import ExperimentSpec
    from motionlearn.report.study_report import ExperimentEntry

DEFAULT_OUT = Path("reproduction")
ROOT = Path(__file__).resolve().parents[2]


# ------------------------------------------------------------------ the study


def split_extra(extra: list[str] | None) -> tuple[list[str], list[str]]:
    """Positional words after ``--protocols p1`` / ``--set a=1``: ``key=value`` ones are overrides, others names."""
    names: list[str] = []
    sets: list[str] = []
    for word in extra or []:
        (sets if "=" in word else names).append(word)
    return names, sets


def selected_protocols(names: list[str]) -> list[str]:
    """Protocol names in the table's order (``PROTOCOLS``' order); all of them when none is named."""
    from motionlearn.study.protocols.registry import PROTOCOLS  # start-up time: the protocols once the study runs

    wanted = [n.strip() for name in names for n in name.split(",") if n.strip()]
    unknown = [n for n in wanted if n not in PROTOCOLS]
    if unknown:
        raise StudyError(f"unknown protocol(s) {', '.join(unknown)}; known: {', '.join(PROTOCOLS)}")
    # names starting with "_" are plug-in test protocols; protocols beyond the source (MODEL.md section 7)
    # declare source_study=False: neither is part of the source's study unless named
    if wanted:
        return [name for name in PROTOCOLS if name in wanted]
    return [name for name in PROTOCOLS if not name.startswith("_") and PROTOCOLS[name].source_study]


def study_specs(protocols: list[str], runs: int, seed: int, overrides: dict[str, Any]) -> list[ExperimentSpec]:
    """One validated spec per protocol (every cell planned here, so a bad --set fails before anything runs)."""
    # start-up time: pydantic and the protocols once the study runs
    from pydantic import ValidationError

    from motionlearn.study.experiment import plan
    from motionlearn.study.protocols.registry import PROTOCOLS
    from motionlearn.core.spec import ExperimentSpec
    from motionlearn.core.paths import SpecError

    specs = []
    for name in protocols:
        document = {
            "protocol": name,
            "runs": 1 if PROTOCOLS[name].deterministic else runs,
            "seed": seed,
            "set": dict(overrides),
            "name": f"reproduce: {name}",
        }
        try:
            spec = ExperimentSpec.model_validate(document)
            plan(spec)
        except ValidationError as exc:
            err = exc.errors()[0]
            raise StudyError(f"{name}: {'.'.join(map(str, err['loc'])) or 'spec'}: {err['msg']}") from None
        except SpecError as exc:
            raise StudyError(f"{name}: {exc}") from None
        specs.append(spec)
    return specs


def command_line(
    runs: int,
    seed: int,
    protocols: list[str],
    sets: list[str],
    server: str | None,
    out: Path,
    retry_failed: bool,
    all_protocols: bool,
    local: bool = False,
    batch: int = 1,
    carry: list[str] | None = None,
    data_dir: Path | None = None,
) -> str:
    words = ["motionlearn", "reproduce", "--runs", str(runs), "--seed", str(seed)]
    if not all_protocols:
        words += ["--protocols", *protocols]
    if sets:
        words += ["--set", *sets]
    if server:
        words += ["--server", server]
    words += ["--out", str(out)]
    if data_dir is not None:
        words += ["--data-dir", str(data_dir)]
    if retry_failed:
        words.append("--retry-failed")
    if local:
        words.append("--local")
    if batch != 1:
        words += ["--batch-runs", str(batch)]
    for folder in carry or []:
        words += ["--carry", folder]
    return shlex.join(words)


def reproduce(
    extra: Annotated[
        Optional[list[str]],
        typer.Argument(
            help="more protocol names and key=value overrides: `--protocols a b --set x=1 y=2` works without "
            "repeating the option",
            show_default=False,
        ),
    ] = None,
    runs: Annotated[
        int,
        typer.Option(
            "--runs", "-n", min=1, help="repetitions per cell of the random protocols (deterministic ones run once)"
        ),
    ] = 30,
    protocols: Annotated[
        list[str],
        typer.Option(
            "--protocols",
            "-p",
            help="only these protocols (names, "
            "repeatable or comma-separated; default: the source's, MODEL.md "
            "section 5, in its order)",
            show_default=False,
        ),
    ] = [],
    server: Annotated[
        Optional[str],
        typer.Option(
            "--server",
            help="URL of a motionlearn API to run on (default: start an embedded service with its data in OUT/data)",
            show_default=False,
        ),
    ] = None,
    out: Annotated[
        Path,
        typer.Option(
            "--out", "-o", help="folder of REPORT.md, results.json, figures/ (and data/ of the embedded service)"
        ),
    ] = DEFAULT_OUT,
    data_dir: Annotated[Optional[Path], typer.Option("--data-dir", help=DATA_DIR_HELP, show_default=False)] = None,
    set_: Annotated[
        list[str],
        typer.Option(
            "--set",
            help="override a field in every protocol: key=value (e.g. network.max_iterations=50 for a reduced run)",
        ),
    ] = [],
    seed: Annotated[int, typer.Option("--seed", "-s", min=0, help="experiment seed of every protocol")] = 0,
    num_cpus: Annotated[
        Optional[int],
        typer.Option("--num-cpus", help="CPUs of the embedded service's local Ray (default: all)", show_default=False),
    ] = None,
    retry_failed: Annotated[
        bool,
        typer.Option(
            "--retry-failed",
            help="resubmit experiments that failed or were cancelled (otherwise they are reported as they are)",
        ),
    ] = False,
    redraw: Annotated[
        bool,
        typer.Option(
            "--redraw",
            help="draw every figure again (by default figures an earlier "
            "report drew from the same finished experiment are kept)",
        ),
    ] = False,
    token: Annotated[
        Optional[str],
        typer.Option(
            "--token",
            envvar="MOTIONLEARN_API_TOKEN",
            show_default=False,
            help="bearer token, if the server requires one",
        ),
    ] = None,
    local: Annotated[
        bool,
        typer.Option(
            "--local",
            help="run on this machine's process pool instead of a service "
            "(motionlearn run's runner; nothing stored, so not resumable)",
        ),
    ] = False,
    batch_runs: Annotated[
        Optional[int],
        typer.Option(
            "--batch-runs",
            min=0,
            show_default=False,
            help="runs of a cell trained together in one process (same "
            "results; 0, the default: runs / processes; 1: one run a "
            "process): --local's pool, or the embedded service's worker; "
            "a --server's worker has its own",
        ),
    ] = None,
    batch: Annotated[Optional[int], typer.Option("--batch", min=0, hidden=True)] = None,
    carry: Annotated[
        list[Path],
        typer.Option(
            "--carry",
            help="an earlier report's folder (repeatable): its "
            "protocols with the very same spec are taken from its results.json "
            "and figures instead of run again (a study finished elsewhere, or "
            "after its service's data is gone)",
            show_default=False,
        ),
    ] = [],
) -> None:
    """Run the whole source study (every protocol of MODEL.md section 5) and write OUT/REPORT.md.

    Re-running the same command reuses the experiments already finished or running instead of computing them again.
    """
    # start-up time: the report, rich and pydantic only when the study runs
    from rich.console import Console

    from motionlearn.report.environment import environment
    from motionlearn.report.study_report import carried_entries, earlier_protocols, write_report
    from motionlearn.core.paths import SpecError, parse_set_args

    err = Console(stderr=True, soft_wrap=True)
    batch = renamed(batch_runs, batch, "--batch", "--batch-runs")

    def say(text: str) -> None:
        err.print(text, highlight=False)

    def fail(message: str, code: int = 1) -> None:
        typer.echo(f"error: {message}", err=True)
        raise typer.Exit(code)

    started = time.monotonic()
    more_names, more_sets = split_extra(extra)
    sets = [*set_, *more_sets]
    try:
        names = selected_protocols([*protocols, *more_names])
        overrides = parse_set_args(sets)
        specs = study_specs(names, runs, seed, overrides)
    except SpecError as exc:
        fail(f"--set {exc.path}: {exc.message}", 2)
    except StudyError as exc:
        fail(str(exc), 2)
    batch, data_dir = backend_batch(batch, server, local, data_dir, fail)
    out = checked_out(out, fail)
    carried: dict[str, Any] = {}
    for folder in carry:
        try:
            refused: dict[str, str] = {}
            found = carried_entries(folder, [s for s in specs if s.to_json() not in carried], out, refused)
        except ValueError as exc:
            fail(f"--carry {folder}: {exc}", 2)
        carried.update(found)
        for name, why in refused.items():
            say(f"--carry {folder}: {name} not carried: {why}")
        say(
            f"--carry {folder}: "
            + (
                ", ".join(e.protocol for e in found.values()) + " carried (the same spec: not run again)"
                if found
                else "no protocol of this study with the same spec"
            )
        )
    todo = [s for s in specs if s.to_json() not in carried]
    total = sum(planned_runs(s) for s in todo)
    say(
        f"reproducing {len(todo)} protocol(s), {total} runs: {', '.join(s.protocol for s in todo) or 'none'}"
        + (f"; overrides {overrides}" if overrides else "; the source's parameters")
    )

    done: dict[str, ExperimentEntry] = {}  # spec.to_json() -> entry, as each experiment ends
    env = environment(ROOT, SERVICE_PACKAGES)
    earlier = earlier_protocols(out)  # the figures of a report already there, before the partial writes

    def meta_now() -> dict[str, Any]:
        return {
            "command": command_line(
                runs,
                seed,
                [s.protocol for s in specs],
                sets,
                server,
                out,
                retry_failed,
                all_protocols=not protocols and not more_names,
                local=local,
                batch=batch,
                carry=[str(c) for c in carry],
                data_dir=data_dir,
            ),
            "service": (
                "none: this machine's process pool (--local" + (f", --batch-runs {batch})" if batch != 1 else ")")
                if local
                else server
                or f"embedded (motionlearn serve, data in {data_dir or out / 'data'}"
                + (f", --batch-runs {batch})" if batch != 1 else ")")
            ),
            "runs": runs,
            "seed": seed,
            "set": overrides,
            "protocols": [s.protocol for s in specs],
            "experiment_ids": {e.protocol: e.experiment_id for e in [*carried.values(), *done.values()]},
            "wall_seconds": time.monotonic() - started,
            "pending": [s.protocol for s in specs if s.to_json() not in carried and s.to_json() not in done],
        }

    def finished_so_far() -> list[ExperimentEntry]:
        return [
            carried.get(s.to_json()) or done[s.to_json()]
            for s in specs
            if s.to_json() in carried or s.to_json() in done
        ]

    def on_entry(entry: ExperimentEntry) -> None:
        """The report so far, rewritten as each protocol ends: what finished survives an interruption, or the
        loss of the service's data, in OUT (``--carry OUT`` takes it up again)."""
        done[json.dumps(entry.spec, sort_keys=True, separators=(",", ":"))] = entry  # = its spec's to_json()
        if meta_now()["pending"]:
            write_report(finished_so_far(), out, meta_now(), env, reuse=not redraw, earlier=earlier)

    failed: list[str] = []

    def ended(f: Finished) -> None:
        if not f.succeeded:
            failed.append(f.spec.protocol)
        with err.status(f"fetching {f.spec.protocol}'s runs (and artifacts)", spinner="dots"):
            on_entry(f.entry())

    def kept() -> str:
        return f"; the protocols that finished are in {out / 'REPORT.md'}" if done else ""

    with study_errors(fail, say, local=local, server=server, kept=kept):
        if todo:
            with open_backend(
                local=local,
                server=server,
                data_dir=data_dir or out / "data",
                log_path=out / "serve.log",
                num_cpus=num_cpus,
                batch=batch,
                token=token,
                retry_failed=retry_failed,
                console=err,
                say=say,
            ) as backend:
                backend.run(todo, ended)

    entries = finished_so_far()
    meta = meta_now()
    del meta["pending"]
    with err.status("drawing the figures and writing the report", spinner="dots"):
        report, data = write_report(entries, out, meta, env, reuse=not redraw, earlier=earlier)
    for entry in entries:
        typer.echo(
            f"{entry.protocol}\t{entry.experiment_id or 'local'}\t{entry.status}\t"
            f"{'carried' if entry.carried_from else 'reused' if entry.reused else 'computed'}\t"
            f"{entry.wall_seconds if entry.wall_seconds is not None else float('nan'):.1f} s"
        )
    say(
        f"report: {report} ({sum(len(e.figures) for e in entries)} figures), numbers: {data}; "
        f"{time.monotonic() - started:.1f} s"
    )
    if failed:
        fail("some experiments did not succeed (see the report)")
