"""``motionlearn ablate``: MODEL.md section 6's ablations as ordinary experiments (the science is
``motionlearn/report/ablations.py``: the catalogue, the plan, the paired statistics and the two outputs).

Each experiment of the plan (one baseline per cell, one sweep over a field's alternatives per field and
cell) goes through the service at ``--server``, or an embedded one (``OUT/data``, log ``OUT/serve.log``),
as ``reproduce`` does and with its machinery: idempotency keys of the canonical spec, so rerunning the
same command reuses every finished experiment and resumes the others; ``--retry-failed`` resubmits
failed ones. ``--local`` runs them on this machine's process pool instead (same numbers). Either way each
experiment that succeeds is recorded, with its runs' metrics, in ``OUT/finished.json`` (``Ledger``), which
a rerun reads first: an ablation resumes by experiment even where the service's data is gone (a new
machine, the folder committed half-way) and with ``--local``.

Before any work the plan and its worst-case cost are printed, and each experiment is checked against the
service's limits (``services/limits.py``, this environment's settings: what an embedded service would
apply); a plan over them is refused with the submission's own message.
"""

from __future__ import annotations

import json
import os
import shlex
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer

from motionlearn.core.results import json_finite
from services.studies.driver import (
    DATA_DIR_HELP,
    SERVICE_PACKAGES,
    Finished,
    backend_batch,
    checked_out,
    open_backend,
    study_errors,
)

if TYPE_CHECKING:
    from motionlearn.report.ablations import Plan

DEFAULT_OUT = Path("ablation")
LEDGER = "finished.json"
LEDGER_FORMAT = "motionlearn.ablate-finished/1"


class LedgerError(ValueError):
    """OUT/finished.json cannot be read as a ledger of finished experiments."""


class Ledger:
    """``OUT/finished.json``: every experiment of the ablation that succeeded, with its runs' metrics.

    Written (atomically) as each experiment ends, keyed by the canonical spec, which with the seed fixes
    every number. A rerun takes what it holds instead of running or fetching it again: so an ablation
    resumes even where the service's data is gone (another machine, a fresh checkout with the folder
    committed) and ``--local`` resumes by experiment. Each entry names the commit of the ablate command
    that recorded it (an embedded service runs that code); delete the file (or an entry) to compute them
    again.
    """

    def __init__(self, path: Path):
        self.path = path
        self.entries: dict[str, dict[str, Any]] = {}
        if not path.exists():
            return
        from motionlearn.core.spec import ExperimentSpec  # start-up time: pydantic once the command runs

        try:
            doc = json.loads(path.read_text())
            if doc.get("format") != LEDGER_FORMAT:
                raise ValueError(f"format {doc.get('format')!r}, expected {LEDGER_FORMAT!r}")
            for entry in doc["experiments"]:
                self.entries[ExperimentSpec.model_validate(entry["spec"]).to_json()] = entry
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise LedgerError(
                f"{path}: not a ledger of finished experiments ({exc}); move it away to run every experiment again"
            ) from None

    def has(self, spec: Any) -> bool:
        return spec.to_json() in self.entries

    def metrics(self, spec: Any) -> dict[tuple[int, int], dict[str, Any]]:
        entry = self.entries.get(spec.to_json())
        if entry is None:
            return {}
        return {(int(r["cell"]), int(r["run"])): r["metrics"] for r in entry["runs"]}

    def record(self, spec: Any, metrics: dict[tuple[int, int], dict[str, Any]], **facts: Any) -> None:
        self.entries[spec.to_json()] = {
            "spec": json.loads(spec.to_json()),
            "name": spec.name,
            **facts,
            "runs": [{"cell": c, "run": r, "metrics": json_finite(m)} for (c, r), m in sorted(metrics.items())],
        }
        doc = {"format": LEDGER_FORMAT, "experiments": list(self.entries.values())}
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(doc, indent=None, separators=(",", ":"), allow_nan=False) + "\n")
        os.replace(tmp, self.path)

    def facts(self, specs: list[Any]) -> dict[str, Any]:
        """For the report: ids, the experiments' own wall times, the commits that computed them."""
        found = [self.entries[s.to_json()] for s in specs if self.has(s)]
        return {
            "experiment_ids": {e["name"]: e["experiment_id"] for e in found if e.get("experiment_id")},
            "experiment_seconds": sum(e.get("wall_seconds") or 0.0 for e in found),
            "computed_by": sorted({e.get("git_commit") or "unknown" for e in found}),
        }


def check_limits(plan: Plan) -> None:
    """Every experiment against the service's limits; raises typer.Exit(2) with the submission's message."""
    # start-up time (`motionlearn --help` loads none of these): the plan, the limits and the HTTP client
    from motionlearn.study.experiment import plan as plan_cells
    from services.client import format_detail
    from services.limits import LimitExceeded, check
    from services.settings import get_settings

    settings = get_settings()
    for spec in plan.experiments:
        try:
            check(spec, plan_cells(spec), settings)
        except LimitExceeded as exc:
            typer.echo(f"error: {spec.name}: " + format_detail([p.error() for p in exc.problems]), err=True)
            raise typer.Exit(2) from None


def command_line(args: dict[str, Any]) -> str:
    words = ["motionlearn", "ablate"]
    for flag, value in args.items():
        if value in (None, False, [], ()):
            continue
        if value is True:
            words.append(flag)
        elif isinstance(value, (list, tuple)):
            for item in value:
                words += [flag, str(item)]
        else:
            words += [flag, str(value)]
    return shlex.join(words)


def ablate(
    runs: Annotated[int, typer.Option("--runs", "-n", help="paired runs per cell and value (at least 2)")] = 10,
    fields: Annotated[
        list[str],
        typer.Option(
            "--fields",
            "-f",
            help="fields to ablate: a MODEL.md section 6 path "
            "(its alternatives; comma-separated or repeated) or path=VALUE (that "
            "alternative; repeat for more). Default: every field of section 6",
            show_default=False,
        ),
    ] = [],
    protocols: Annotated[
        list[str],
        typer.Option(
            "--protocols",
            "-p",
            help="cells' protocols (default: nn-dependent "
            "and nn-seeded, plus haea-robots for the fields level 0 and HAEA "
            "read)",
            show_default=False,
        ),
    ] = [],
    joints: Annotated[
        list[int], typer.Option("--joints", "-j", help="robots (default: 2 and 3 DOF)", show_default=False)
    ] = [],
    set_: Annotated[
        list[str],
        typer.Option(
            "--set",
            help="override a field in every cell, key=value (e.g. network.precision=float32-fma, stated in the report)",
        ),
    ] = [],
    seed: Annotated[int, typer.Option("--seed", "-s", min=0, help="experiment seed (the pairing's seeds)")] = 0,
    out: Annotated[
        Path,
        typer.Option("--out", "-o", help="folder of ABLATIONS.md, ablations.json (and data/ of the embedded service)"),
    ] = DEFAULT_OUT,
    server: Annotated[
        Optional[str],
        typer.Option(
            "--server",
            help="URL of a motionlearn API (default: an embedded service, data in OUT/data)",
            show_default=False,
        ),
    ] = None,
    data_dir: Annotated[Optional[Path], typer.Option("--data-dir", help=DATA_DIR_HELP, show_default=False)] = None,
    local: Annotated[
        bool,
        typer.Option(
            "--local",
            help="this machine's process pool instead of a service "
            "(same numbers; resumes by experiment, OUT/finished.json)",
        ),
    ] = False,
    num_cpus: Annotated[
        Optional[int],
        typer.Option(
            "--num-cpus",
            help="CPUs of the embedded service's Ray, or --local's processes (default: all)",
            show_default=False,
        ),
    ] = None,
    batch: Annotated[
        Optional[int],
        typer.Option(
            "--batch-runs",
            min=0,
            show_default=False,
            help="runs of a cell "
            "trained together in one process (same results; 0, the default: "
            "runs / processes, the networks' lanes full): --local's pool or "
            "the embedded service's worker; a --server's worker has its "
            "own",
        ),
    ] = None,
    retry_failed: Annotated[
        bool, typer.Option("--retry-failed", help="resubmit experiments that failed or were cancelled")
    ] = False,
    plan_only: Annotated[bool, typer.Option("--plan", help="print the plan and its cost, run nothing")] = False,
    report_only: Annotated[
        bool,
        typer.Option(
            "--report-only",
            help="run nothing: write ABLATIONS.md and "
            "ablations.json from what OUT/finished.json holds, the rest listed "
            "as pending (a look at a long ablation half-way)",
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
) -> None:
    """Ablate MODEL.md section 6's assumptions: default against each alternative on paired runs; write
    OUT/ABLATIONS.md and OUT/ablations.json. Rerunning the same command reuses the finished experiments."""
    # start-up time: the science and Rich only when the command runs
    from rich.console import Console

    from motionlearn.report import ablations as ab
    from motionlearn.report.distance import summary
    from motionlearn.core.paths import SpecError, parse_set_args

    err = Console(stderr=True, soft_wrap=True)

    def say(text: str) -> None:
        err.print(text, highlight=False, markup=False)

    def fail(message: str, code: int = 1) -> None:
        typer.echo(f"error: {message}", err=True)
        raise typer.Exit(code)

    started = time.monotonic()
    given_batch = batch
    if report_only and (server or local):
        fail("--report-only runs nothing: give it without --server or --local", 2)
    batch, data_dir = backend_batch(batch, server, local, data_dir, fail)
    try:
        sets = parse_set_args(set_)
        plan = ab.make_plan(fields=fields, protocols=protocols, joints=joints, runs=runs, seed=seed, sets=sets)
    except SpecError as exc:
        fail(f"--set {exc.path}: {exc.message}", 2)
    except ab.AblateError as exc:
        fail(str(exc), 2)
    estimate = ab.cost(plan, cpus=num_cpus or os.cpu_count() or 1)
    for line in ab.plan_text(plan, estimate):
        say(line)
    check_limits(plan)
    if plan_only:
        if (Path(out) / LEDGER).is_file():  # what a rerun would take from the ledger (nothing is made or run)
            try:
                held = Ledger(Path(out) / LEDGER)
            except LedgerError as exc:
                fail(str(exc), 2)
            left = [spec for spec in plan.experiments if not held.has(spec)]
            left_estimate = ab.cost(plan, cpus=num_cpus or os.cpu_count() or 1, only=left)
            say(
                f"{len(plan.experiments) - len(left)} of {len(plan.experiments)} experiments are in "
                f"{Path(out) / LEDGER}: a run computes the other {len(left)}, {left_estimate['runs']} runs, worst "
                f"case {ab.hours(left_estimate['cpu_seconds_worst'])} CPU"
            )
        return
    out = checked_out(out, fail)

    try:
        ledger = Ledger(out / LEDGER)
    except LedgerError as exc:
        fail(str(exc), 2)
    carried = [spec for spec in plan.experiments if ledger.has(spec)]
    todo = [spec for spec in plan.experiments if not ledger.has(spec)]
    if carried:
        say(
            f"{len(carried)} of {len(plan.experiments)} experiments finished earlier: their runs are taken from "
            f"{out / LEDGER} (delete it to run them again)"
        )
    from motionlearn.report.environment import environment  # start-up time: the report's helpers once the command runs

    env = environment(packages=SERVICE_PACKAGES)
    commit = env["git_commit"] + ("-dirty" if env["git_dirty"] else "") if env["git_commit"] else None
    reused, failed = len(carried), []

    def ended(f: Finished) -> None:
        nonlocal reused
        reused += int(f.reused)
        if not f.succeeded:
            failed.append(f"{f.spec.name}: {f.status}" + (f" ({f.error})" if f.error else ""))
            return
        ledger.record(
            f.spec,
            ab.run_metrics(f.spec, f.results()),
            experiment_id=f.experiment_id,
            finished_at=f.finished_at,
            wall_seconds=f.wall_seconds,
            git_commit=commit,
        )

    def kept() -> str:
        return f"; the experiments that finished are in {out / LEDGER}"

    with study_errors(fail, say, local=local, server=server, kept=kept):
        if todo and not report_only:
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

    results = {spec.to_json(): ledger.metrics(spec) for spec in plan.experiments}
    facts = {
        **ledger.facts(plan.experiments),
        "reused": reused,
        "carried": len(carried),
        "failed": failed,
        "pending": [spec.name for spec in plan.experiments if not ledger.has(spec)],
        "environment": env,
    }
    entries = ab.analyse(plan, results)
    distance = summary(plan, results)
    invocation = command_line(
        {
            "--runs": runs,
            "--fields": fields,
            "--protocols": protocols,
            "--joints": joints,
            "--set": set_,
            "--seed": seed,
            "--out": str(out),
            "--server": server,
            "--data-dir": str(data_dir) if data_dir is not None else None,
            "--local": local,
            "--num-cpus": num_cpus,
            "--batch-runs": given_batch,
            "--report-only": report_only,
        }
    )
    meta = {
        "generated_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "command": invocation,
        "service": (
            f"none (--report-only: what {out / LEDGER} holds)"
            if report_only
            else "none: this machine's process pool (--local)"
            if local
            else server or f"embedded (motionlearn serve, data in {data_dir or out / 'data'})"
        ),
        "cost": {k: v for k, v in estimate.items() if k != "per_experiment"},
        "wall_seconds": time.monotonic() - started,
        **facts,
    }
    (out / "ablations.json").write_text(
        json.dumps(ab.document(plan, entries, meta, distance), indent=1, allow_nan=False)
    )
    (out / "ABLATIONS.md").write_text(ab.markdown(plan, entries, meta, distance))
    say(
        f"ablations: {out / 'ABLATIONS.md'}, numbers: {out / 'ablations.json'}; {len(entries)} comparisons, "
        f"{time.monotonic() - started:.1f} s"
        + (f"; {len(facts['pending'])} of {len(plan.experiments)} experiments pending" if facts["pending"] else "")
    )
    if facts["failed"]:
        fail("some experiments did not succeed: " + "; ".join(facts["failed"]))
