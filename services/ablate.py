"""``motionlearn ablate``: MODEL.md section 6's ablations as ordinary experiments (the science is
``motionlearn/ablate.py``: the catalogue, the plan, the paired statistics and the two outputs).

Each experiment of the plan (one baseline per cell, one sweep over a field's alternatives per field and
cell) goes through the service at ``--server``, or an embedded one (``OUT/data``, log ``OUT/serve.log``),
as ``reproduce`` does and with its machinery: idempotency keys of the canonical spec, so rerunning the
same command reuses every finished experiment and resumes the others; ``--retry-failed`` resubmits
failed ones. ``--local`` runs them on this machine's process pool instead (same numbers; nothing stored,
so not resumable).

Before any work the plan and its worst-case cost are printed, and each experiment is checked against the
service's limits (``services/limits.py``, this environment's settings: what an embedded service would
apply); a plan over them is refused with the submission's own message.
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import time
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Callable, Iterator, Optional

import typer

from services.reproduce import ReproduceError, embedded_service, rebuild_result, run_study, wall_seconds

if TYPE_CHECKING:
    from motionlearn.ablate import Plan
    from services.client import Client

DEFAULT_OUT = Path("ablation")


def _fetch_results(client: Client, info: dict[str, Any]) -> dict[tuple[int, int], Any]:
    """Every succeeded run's result (no artifacts: an ablation needs the numbers alone)."""
    results = {}
    for run in client.runs(info["id"]):
        if run["status"] == "succeeded":
            results[(int(run["cell_index"]), int(run["run_index"]))] = rebuild_result(client.run(run["id"]), {})
    return results


def check_limits(plan: Plan) -> None:
    """Every experiment against the service's limits; raises typer.Exit(2) with the submission's message."""
    # start-up time (`motionlearn --help` loads none of these): the plan, the limits and the HTTP client
    from motionlearn.experiment import plan as plan_cells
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


def run_through_service(client: Client, plan: Plan, retry_failed: bool, console: Any,
                        say: Callable[[str], None]) -> tuple[dict[str, dict], dict[str, Any]]:
    """Submit (or find again) and follow every experiment; (results by spec JSON, facts for the report)."""
    finished = run_study(client, plan.experiments, retry_failed=retry_failed, console=console, out=say)
    results, ids, reused, seconds, failed = {}, {}, 0, 0.0, []
    for spec, info, was_reused in finished:
        results[spec.to_json()] = _fetch_results(client, info)
        ids[spec.name] = info["id"]
        reused += int(was_reused)
        seconds += wall_seconds(info) or 0.0
        if info["status"] != "succeeded":
            failed.append(f"{spec.name}: {info['status']}" + (f" ({info['error']})" if info.get("error") else ""))
    return results, {"experiment_ids": ids, "reused": reused, "experiment_seconds": seconds, "failed": failed}


def run_locally(plan: Plan, workers: int | None, batch: int, say: Callable[[str], None]
                ) -> tuple[dict[str, dict], dict[str, Any]]:
    from motionlearn.runner import run_experiment  # start-up time: the process pool once it runs

    results, seconds = {}, 0.0
    for i, spec in enumerate(plan.experiments):
        outcome = run_experiment(spec, workers=workers, batch=batch)
        results[spec.to_json()] = outcome.results
        seconds += outcome.wall_seconds
        say(f"[{i + 1}/{len(plan.experiments)}] {spec.name}: {len(outcome.results)} runs, "
            f"wall {outcome.wall_seconds:.1f} s")
    return results, {"experiment_ids": {}, "reused": 0, "experiment_seconds": seconds, "failed": []}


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
    fields: Annotated[list[str], typer.Option("--fields", "-f", help="fields to ablate: a MODEL.md section 6 path "
                                              "(its alternatives; comma-separated or repeated) or path=VALUE (that "
                                              "alternative; repeat for more). Default: every field of section 6",
                                              show_default=False)] = [],
    protocols: Annotated[list[str], typer.Option("--protocols", "-p", help="cells' protocols (default: nn-dependent "
                                                 "and nn-seeded, plus haea-robots for the fields level 0 and HAEA "
                                                 "read)", show_default=False)] = [],
    joints: Annotated[list[int], typer.Option("--joints", "-j", help="robots (default: 2 and 3 DOF)",
                                              show_default=False)] = [],
    set_: Annotated[list[str], typer.Option("--set", help="override a field in every cell, key=value (e.g. "
                                            "network.precision=float32-fma, stated in the report)")] = [],
    seed: Annotated[int, typer.Option("--seed", "-s", min=0, help="experiment seed (the pairing's seeds)")] = 0,
    out: Annotated[Path, typer.Option("--out", "-o", help="folder of ABLATIONS.md, ablations.json (and data/ "
                                      "of the embedded service)")] = DEFAULT_OUT,
    server: Annotated[Optional[str], typer.Option("--server", help="URL of a motionlearn API (default: an "
                                                  "embedded service, data in OUT/data)", show_default=False)] = None,
    local: Annotated[bool, typer.Option("--local", help="this machine's process pool instead of a service "
                                        "(same numbers; not resumable)")] = False,
    num_cpus: Annotated[Optional[int], typer.Option("--num-cpus", help="CPUs of the embedded service's Ray, or "
                                                    "--local's processes (default: all)", show_default=False)] = None,
    batch: Annotated[int, typer.Option("--batch-runs", min=0, help="runs of a cell trained together in one "
                                       "process (same results; 0: runs / processes): --local's pool or the embedded "
                                       "service's worker; a --server's worker has its own")] = 1,
    retry_failed: Annotated[bool, typer.Option("--retry-failed", help="resubmit experiments that failed or were "
                                               "cancelled")] = False,
    plan_only: Annotated[bool, typer.Option("--plan", help="print the plan and its cost, run nothing")] = False,
    token: Annotated[Optional[str], typer.Option("--token", envvar="MOTIONLEARN_API_TOKEN", show_default=False,
                                                 help="bearer token, if the server requires one")] = None,
) -> None:
    """Ablate MODEL.md section 6's assumptions: default against each alternative on paired runs; write
    OUT/ABLATIONS.md and OUT/ablations.json. Rerunning the same command reuses the finished experiments."""
    # start-up time: the science, Rich and the HTTP client only when the command runs
    import httpx
    from rich.console import Console

    from motionlearn import ablate as ab
    from motionlearn.spec import SpecError, parse_set_args
    from services.client import ApiError, Client, format_detail

    err = Console(stderr=True, soft_wrap=True)

    def say(text: str) -> None:
        err.print(text, highlight=False, markup=False)

    def fail(message: str, code: int = 1) -> None:
        typer.echo(f"error: {message}", err=True)
        raise typer.Exit(code)

    started = time.monotonic()
    if local and server:
        fail("--local runs on this machine: give it without --server", 2)
    if batch != 1 and server:
        fail("--batch-runs applies to --local and to the embedded service; a --server's worker batches as its "
             "MOTIONLEARN_BATCH_RUNS says", 2)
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
        return
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    @contextmanager
    def service() -> Iterator[str]:
        if server:
            yield server
        else:
            with embedded_service(out / "data", out / "serve.log", num_cpus, say, batch_runs=batch) as url:
                yield url

    previous = {sig: signal.signal(sig, signal.default_int_handler) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        if local:
            results, facts = run_locally(plan, num_cpus, batch, say)
        else:
            with service() as url, Client(url, token, timeout=60.0) as client:
                client.health()
                results, facts = run_through_service(client, plan, retry_failed, err, say)
    except KeyboardInterrupt:
        say("interrupted: " + ("a --local ablation keeps nothing" if local else
                               "the experiments already submitted are kept; run the same command again to resume"))
        raise typer.Exit(130) from None
    except ApiError as exc:
        fail(format_detail(exc.detail), 2 if exc.status_code == 422 else 1)
    except httpx.TransportError as exc:
        fail(f"cannot reach the motionlearn API at {server or 'the embedded service'} ({exc.__class__.__name__}: "
             f"{exc})")
    except ReproduceError as exc:
        fail(str(exc))
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    entries = ab.analyse(plan, results)
    invocation = command_line({"--runs": runs, "--fields": fields, "--protocols": protocols, "--joints": joints,
                               "--set": set_, "--seed": seed, "--out": str(out), "--server": server,
                               "--local": local, "--num-cpus": num_cpus, "--batch-runs": batch if batch != 1 else None})
    meta = {
        "generated_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "command": invocation,
        "service": ("none: this machine's process pool (--local)" if local
                    else server or f"embedded (motionlearn serve, data in {out / 'data'})"),
        "cost": {k: v for k, v in estimate.items() if k != "per_experiment"},
        "wall_seconds": time.monotonic() - started,
        **facts,
    }
    (out / "ablations.json").write_text(json.dumps(ab.document(plan, entries, meta), indent=1, allow_nan=False))
    (out / "ABLATIONS.md").write_text(ab.markdown(plan, entries, meta))
    say(f"ablations: {out / 'ABLATIONS.md'}, numbers: {out / 'ablations.json'}; {len(entries)} comparisons, "
        f"{time.monotonic() - started:.1f} s")
    if facts["failed"]:
        fail("some experiments did not succeed: " + "; ".join(facts["failed"]))
