"""``motionlearn reproduce``: the whole source study (MODEL.md section 5) in one command.

Every protocol of ``motionlearn.protocols.PROTOCOLS`` (the table's order) runs at the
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
``motionlearn.report`` writes ``OUT/REPORT.md``, ``OUT/results.json`` and the
protocols' own figures in ``OUT/figures/<protocol>/``.

httpx (the client) is imported inside the functions: ``motionlearn --help`` stays fast.
"""

from __future__ import annotations

import hashlib
import json
import shlex
import signal
import time
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Callable, Iterator, Optional

import typer

from motionlearn.cli import renamed
from motionlearn.core.results import RunResult

if TYPE_CHECKING:
    from motionlearn.report.study_report import ExperimentEntry
    from motionlearn.core.spec import ExperimentSpec
    from services.client import Client

TERMINAL = ("succeeded", "failed", "cancelled")
KEY_PREFIX = "reproduce-"
WAIT_SECONDS = 20.0
"""Long-poll of GET /experiments/{id}?wait=: the bar's in-run progress updates at least this often."""
LOG_EVERY_SECONDS = 60.0
"""Without a terminal (logs, pipes): at most one progress line this often, when a run has finished."""
START_TIMEOUT = 180.0
"""Seconds the embedded service may take to answer /healthz (Ray's start included)."""
DEFAULT_OUT = Path("reproduction")
ROOT = Path(__file__).resolve().parents[2]


class ReproduceError(RuntimeError):
    """A problem that ends the command with a message (not a traceback)."""


# ------------------------------------------------------------------ the study


def split_extra(extra: list[str] | None) -> tuple[list[str], list[str]]:
    """Positional words after ``--protocols p1`` / ``--set a=1``: ``key=value`` ones are overrides, others names."""
    names, sets = [], []
    for word in extra or []:
        (sets if "=" in word else names).append(word)
    return names, sets


def selected_protocols(names: list[str]) -> list[str]:
    """Protocol names in the table's order (``PROTOCOLS``' order); all of them when none is named."""
    from motionlearn.study.protocols.registry import PROTOCOLS  # start-up time: the protocols once the study runs

    wanted = [n.strip() for name in names for n in name.split(",") if n.strip()]
    unknown = [n for n in wanted if n not in PROTOCOLS]
    if unknown:
        raise ReproduceError(f"unknown protocol(s) {', '.join(unknown)}; known: {', '.join(PROTOCOLS)}")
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
    from motionlearn.core.spec import ExperimentSpec, SpecError

    specs = []
    for name in protocols:
        document = {"protocol": name, "runs": 1 if PROTOCOLS[name].deterministic else runs, "seed": seed,
                    "set": dict(overrides), "name": f"reproduce: {name}"}
        try:
            spec = ExperimentSpec.model_validate(document)
            plan(spec)
        except ValidationError as exc:
            err = exc.errors()[0]
            raise ReproduceError(f"{name}: {'.'.join(map(str, err['loc'])) or 'spec'}: {err['msg']}") from None
        except SpecError as exc:
            raise ReproduceError(f"{name}: {exc}") from None
        specs.append(spec)
    return specs


def idempotency_key(spec: ExperimentSpec, retry: int = 0) -> str:
    """``reproduce-<sha256 of the canonical spec JSON>`` (``-retryN`` for the N-th resubmission)."""
    digest = hashlib.sha256(spec.to_json().encode()).hexdigest()
    return KEY_PREFIX + digest + (f"-retry{retry}" if retry else "")


def planned_runs(spec: ExperimentSpec) -> int:
    from motionlearn.study.experiment import plan  # start-up time, as above

    return len(plan(spec)) * spec.runs


# ------------------------------------------------------------------ the service


DATA_DIR_HELP = ("the embedded service's data folder (default: OUT/data): e.g. ./data, the one `motionlearn serve` "
                 "uses, so that `list` and the dashboard see the study's experiments (with that service stopped; "
                 "while it runs, give --server instead)")


def checked_out(out: Path | str, fail: Callable[..., None]) -> Path:
    """--out: the report's folder, refused before any work where it names a file or cannot be made (a file in
    the way of one of its parents, no permission), so no study runs only to lose its report at the end."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        fail(f"--out {out}: a file, not a folder (the report's folder)", 2)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        fail(f"--out {out}: cannot make the folder ({exc.strerror})", 2)
    return out


def checked_data_dir(data_dir: Path | None, server: str | None, local: bool, fail: Callable[..., None]) -> Path | None:
    """--data-dir for the embedded service: refused with --server or --local, or when it names a file (before any
    work)."""
    if data_dir is None:
        return None
    if server or local:
        fail("--data-dir is the embedded service's: give it without --server or --local", 2)
    if data_dir.exists() and not data_dir.is_dir():
        fail(f"--data-dir {data_dir}: a file, not a folder", 2)
    return data_dir


@contextmanager
def embedded_service(data_dir: Path, log_path: Path, num_cpus: int | None = None,
                     say: Callable[[str], None] = lambda _: None, batch_runs: int = 1) -> Iterator[str]:
    """``motionlearn serve`` in a subprocess on a free loopback port (data in ``data_dir``); yields its URL.

    ``services.serve_process`` with this shell's environment (limits, plug-ins...), in its own session, so
    that a Ctrl-C here reaches it once, from us: it stops gracefully and hands its runs in flight back to
    the queue (resumed by the next invocation).
    """
    from services.serve_process import ServeError, serve_process  # start-up time: httpx

    try:
        with serve_process(data_dir.parent, data_dir=data_dir, log=log_path, num_cpus=num_cpus,
                           batch_runs=batch_runs, inherit_env=True, new_session=True,
                           start_timeout=START_TIMEOUT, stop_timeout=90, say=say) as served:
            yield served.url
    except ServeError as exc:
        raise ReproduceError(f"the embedded service failed: {exc}") from None


def submit(client: Client, spec: ExperimentSpec, key: str) -> tuple[dict[str, Any], bool]:
    """POST /experiments with the key: (the experiment's body, True if this request created it)."""
    response = client._check(client.http.post("/experiments", json=spec.model_dump(mode="json"),
                                              headers={"Idempotency-Key": key}))
    return response.json(), response.status_code == 202


def submit_study_experiment(client: Client, spec: ExperimentSpec, retry_failed: bool
                            ) -> tuple[dict[str, Any], bool]:
    """The study's experiment for ``spec``: the existing one (same key) or a new one; (GET body, reused)."""
    retry = 0
    while True:
        created, fresh = submit(client, spec, idempotency_key(spec, retry))
        info, _ = client.experiment(created["id"])
        if retry_failed and info["status"] in ("failed", "cancelled"):
            retry += 1
            continue
        return info, not fresh


def wall_seconds(info: dict[str, Any]) -> float | None:
    """finished_at - created_at of an experiment (the API's timestamps), None while it runs."""
    if not info.get("finished_at"):
        return None
    created = datetime.fromisoformat(str(info["created_at"]).replace("Z", "+00:00"))
    finished = datetime.fromisoformat(str(info["finished_at"]).replace("Z", "+00:00"))
    return (finished - created).total_seconds()


def _nan(value: Any) -> Any:
    """JSON's null back to NaN in numbers (the API maps NaN/inf to null)."""
    return float("nan") if value is None else value


def rebuild_result(detail: dict[str, Any], artifacts: dict[str, bytes]) -> RunResult:
    """A RunResult from GET /runs/{id} and its downloaded artifacts: what the run returned (NaN for null)."""
    data = {
        "metrics": {k: _nan(v) for k, v in (detail.get("metrics") or {}).items()},
        "groups": [{**g, "metrics": {k: _nan(v) for k, v in g.get("metrics", {}).items()}}
                   for g in detail.get("groups") or []],
        "histories": {k: [_nan(v) for v in vs] for k, vs in (detail.get("histories") or {}).items()},
        "records": detail.get("records") or {},
    }
    return RunResult.from_json(data, artifacts)


def download_artifact(client: Client, run_id: str, name: str, meta: dict[str, Any]) -> bytes:
    response = client._check(client.http.get(meta["url"]))
    data = response.content
    digest = hashlib.sha256(data).hexdigest()
    if meta.get("sha256") and digest != meta["sha256"]:
        raise ReproduceError(f"run {run_id}: artifact {name} has sha256 {digest}, the server states {meta['sha256']}")
    return data


def fetch_entry(client: Client, spec: ExperimentSpec, info: dict[str, Any], reused: bool) -> ExperimentEntry:
    """Every succeeded run of the experiment as a RunResult (artifacts included), summarized here."""
    from motionlearn.report.study_report import make_entry  # start-up time: the report once the study runs

    results: dict[tuple[int, int], RunResult] = {}
    seconds: dict[tuple[int, int], float] = {}
    for run in client.runs(info["id"]):
        if run["status"] != "succeeded":
            continue
        detail = client.run(run["id"])
        artifacts = {name: download_artifact(client, run["id"], name, meta)
                     for name, meta in (detail.get("artifacts") or {}).items()}
        key = (int(run["cell_index"]), int(run["run_index"]))
        results[key] = rebuild_result(detail, artifacts)
        if run.get("wall_seconds") is not None:
            seconds[key] = float(run["wall_seconds"])
    return make_entry(spec, results, experiment_id=info["id"], status=info["status"],
                      created_at=info.get("created_at"), finished_at=info.get("finished_at"),
                      wall_seconds=wall_seconds(info), run_seconds=seconds, reused=reused, error=info.get("error"))


# ------------------------------------------------------------------ running the study


def _running_text(info: dict[str, Any]) -> str:
    p = info["progress"]
    running = p.get("running") or {}
    text = f"{p['runs_done']}/{p['runs_total']} runs"
    if p.get("runs_running"):
        text += f", {p['runs_running']} running"
        if running.get("total"):
            text += f" (in-run {running.get('done', 0)}/{running['total']} targets"
            if running.get("work_total"):
                text += f", work {min(1.0, float(running.get('work_done', 0)) / float(running['work_total'])):.0%}"
            text += ")"
    return text


def _fraction_running(info: dict[str, Any]) -> float:
    """Runs' worth of the experiment's work done: the API's work_fraction (runs weighted by their cell's cost,
    running ones by their work: services/api/progress.py) times its runs; from a server without it, runs
    done plus the running ones' share of targets."""
    p = info["progress"]
    if isinstance(p.get("work_fraction"), (int, float)):
        return float(p["work_fraction"]) * p["runs_total"]
    running = p.get("running") or {}
    share = 0.0
    if p.get("runs_running") and running.get("total"):
        share = p["runs_running"] * min(1.0, float(running.get("done", 0)) / float(running["total"]))
    return p["runs_done"] + share


def run_study(client: Client, specs: list[ExperimentSpec], *, retry_failed: bool = False,
              console: Any = None, out: Callable[[str], None] = print,
              on_finished: Callable[[ExperimentSpec, dict, bool], None] | None = None
              ) -> list[tuple[ExperimentSpec, dict, bool]]:
    """Submit (or find again) and follow each experiment in turn; returns (spec, final GET body, reused).
    ``on_finished(spec, body, reused)`` is called as each one ends (before the next is followed).

    The next experiment is submitted as soon as every run of the current one has been claimed (none
    queued), not when it ends: the cores its last runs leave free take the next one's runs instead of
    idling until the slowest run ends. So the walls of neighbouring experiments overlap a little.
    """
    # start-up time: rich's progress bar once the study runs
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TaskProgressColumn, TextColumn,
                               TimeElapsedColumn)

    totals = [planned_runs(s) for s in specs]
    finished: list[tuple[ExperimentSpec, dict, bool]] = []
    ahead: dict[int, tuple[dict, bool]] = {}   # experiments submitted before their turn
    done_before = 0.0
    interactive = console is not None and console.is_terminal
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TaskProgressColumn(),
                  TimeElapsedColumn(), console=console, disable=not interactive, transient=False) as bar:
        task = bar.add_task("reproduce", total=sum(totals))
        for i, (spec, total) in enumerate(zip(specs, totals)):
            head = f"[{i + 1}/{len(specs)}] {spec.protocol}"
            info, reused = ahead.pop(i) if i in ahead else submit_study_experiment(client, spec, retry_failed)
            etag = None
            if not interactive:
                out(f"{head}: experiment {info['id']} ({'reused, ' if reused else ''}{info['status']}, "
                    f"{total} runs)")
            last_done, last_line = info["progress"]["runs_done"], time.monotonic()
            while True:
                bar.update(task, completed=done_before + _fraction_running(info),
                           description=f"{head} · {_running_text(info)}")
                if info["status"] in TERMINAL:
                    break
                if i + 1 < len(specs) and i + 1 not in ahead and info["progress"]["runs_queued"] == 0:
                    ahead[i + 1] = submit_study_experiment(client, specs[i + 1], retry_failed)
                if not interactive and info["progress"]["runs_done"] != last_done \
                        and time.monotonic() - last_line >= LOG_EVERY_SECONDS:  # logs: a line now and then
                    out(f"{head}: {_running_text(info)}")
                    last_done, last_line = info["progress"]["runs_done"], time.monotonic()
                body, etag = client.experiment(info["id"], wait=WAIT_SECONDS, etag=etag)
                info = body if body is not None else info
            done_before += info["progress"]["runs_total"]
            bar.update(task, completed=done_before)
            wall = wall_seconds(info)
            line = (f"{head}: {info['status']}, {info['progress']['runs_succeeded']}/{info['progress']['runs_total']} "
                    f"runs succeeded, wall {wall:.1f} s" if wall is not None else f"{head}: {info['status']}")
            if info.get("error"):
                line += f" ({info['error']})"
            if interactive:
                bar.console.print(line, highlight=False)
            else:
                out(line)
            finished.append((spec, info, reused))
            if on_finished is not None:
                on_finished(spec, info, reused)
    return finished


def run_study_locally(specs: list[ExperimentSpec], workers: int | None, batch: int,
                      out: Callable[[str], None] = print,
                      on_entry: Callable[[ExperimentEntry], None] | None = None) -> list[ExperimentEntry]:
    """The experiments on this machine's process pool: ``batch`` 0 (the default) all at once in one queue
    (``runner.run_study``: runs of every protocol with the same networks share the engines' lanes; an entry
    as each experiment's last run ends, its wall time from its first run's start); otherwise each in turn
    (``runner.run_experiment``)."""
    # start-up time: the pool and the report once the study runs
    from motionlearn.report.study_report import make_entry
    from motionlearn.study.runner import run_experiment, run_study

    entries: list[ExperimentEntry] = []
    heads = [f"[{i + 1}/{len(specs)}] {spec.protocol}" for i, spec in enumerate(specs)]
    last = [time.monotonic()]

    def on_run_done(i: int, done: int, total: int) -> None:
        if done == total or time.monotonic() - last[0] >= LOG_EVERY_SECONDS:
            last[0] = time.monotonic()
            out(f"{heads[i]}: {done}/{total} runs done")

    def finished(i: int, outcome) -> None:
        out(f"{heads[i]}: succeeded, {len(outcome.results)} runs, wall {outcome.wall_seconds:.1f} s")
        entries.append(make_entry(specs[i], outcome.results, experiment_id=None, status="succeeded",
                                  wall_seconds=outcome.wall_seconds, reused=False))
        if on_entry is not None:
            on_entry(entries[-1])

    if batch == 0:
        out(f"{len(specs)} experiments, {sum(planned_runs(spec) for spec in specs)} runs on this machine in one queue "
            "(runs with the same networks trained together)")
        run_study(specs, workers=workers, on_run_done=on_run_done, on_experiment_done=finished)
        return entries
    for i, spec in enumerate(specs):
        out(f"{heads[i]}: {planned_runs(spec)} runs on this machine" + (f", batches of {batch}" if batch != 1 else ""))
        outcome = run_experiment(spec, workers=workers, batch=batch,
                                 on_run_done=lambda done, total, i=i: on_run_done(i, done, total))
        finished(i, outcome)
    return entries


def command_line(runs: int, seed: int, protocols: list[str], sets: list[str], server: str | None, out: Path,
                 retry_failed: bool, all_protocols: bool, local: bool = False, batch: int = 1,
                 carry: list[str] | None = None, data_dir: Path | None = None) -> str:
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
    extra: Annotated[Optional[list[str]], typer.Argument(
        help="more protocol names and key=value overrides: `--protocols a b --set x=1 y=2` works without "
             "repeating the option", show_default=False)] = None,
    runs: Annotated[int, typer.Option("--runs", "-n", min=1, help="repetitions per cell of the random protocols "
                                      "(deterministic ones run once)")] = 30,
    protocols: Annotated[list[str], typer.Option("--protocols", "-p", help="only these protocols (names, "
                                                 "repeatable or comma-separated; default: the source's, MODEL.md "
                                                 "section 5, in its order)", show_default=False)] = [],
    server: Annotated[Optional[str], typer.Option("--server", help="URL of a motionlearn API to run on "
                                                  "(default: start an embedded service with its data in OUT/data)",
                                                  show_default=False)] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="folder of REPORT.md, results.json, figures/ "
                                      "(and data/ of the embedded service)")] = DEFAULT_OUT,
    data_dir: Annotated[Optional[Path], typer.Option("--data-dir", help=DATA_DIR_HELP, show_default=False)] = None,
    set_: Annotated[list[str], typer.Option("--set", help="override a field in every protocol: key=value "
                                            "(e.g. network.max_iterations=50 for a reduced run)")] = [],
    seed: Annotated[int, typer.Option("--seed", "-s", min=0, help="experiment seed of every protocol")] = 0,
    num_cpus: Annotated[Optional[int], typer.Option("--num-cpus", help="CPUs of the embedded service's local Ray "
                                                    "(default: all)", show_default=False)] = None,
    retry_failed: Annotated[bool, typer.Option("--retry-failed", help="resubmit experiments that failed or were "
                                               "cancelled (otherwise they are reported as they are)")] = False,
    redraw: Annotated[bool, typer.Option("--redraw", help="draw every figure again (by default figures an earlier "
                                         "report drew from the same finished experiment are kept)")] = False,
    token: Annotated[Optional[str], typer.Option("--token", envvar="MOTIONLEARN_API_TOKEN", show_default=False,
                                                 help="bearer token, if the server requires one")] = None,
    local: Annotated[bool, typer.Option("--local", help="run on this machine's process pool instead of a service "
                                        "(motionlearn run's runner; nothing stored, so not resumable)")] = False,
    batch_runs: Annotated[Optional[int], typer.Option("--batch-runs", min=0, show_default=False,
                                                      help="runs of a cell trained together in one process (same "
                                                      "results; 0, the default: runs / processes; 1: one run a "
                                                      "process): --local's pool, or the embedded service's worker; "
                                                      "a --server's worker has its own")] = None,
    batch: Annotated[Optional[int], typer.Option("--batch", min=0, hidden=True)] = None,
    carry: Annotated[list[Path], typer.Option("--carry", help="an earlier report's folder (repeatable): its "
                                              "protocols with the very same spec are taken from its results.json "
                                              "and figures instead of run again (a study finished elsewhere, or "
                                              "after its service's data is gone)", show_default=False)] = [],
) -> None:
    """Run the whole source study (every protocol of MODEL.md section 5) and write OUT/REPORT.md.

    Re-running the same command reuses the experiments already finished or running instead of computing them again.
    """
    # start-up time: the HTTP client, the report, rich and pydantic only when the study runs
    import httpx
    from rich.console import Console

    from motionlearn.report.study_report import carried_entries, earlier_protocols, environment, write_report
    from motionlearn.core.spec import SpecError, parse_set_args
    from services.client import ApiError, Client, format_detail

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
    except ReproduceError as exc:
        fail(str(exc), 2)
    if local and server:
        fail("--local runs on this machine: give it without --server", 2)
    data_dir = checked_data_dir(data_dir, server, local, fail)
    if batch is not None and server:
        fail("--batch-runs applies to --local and to the embedded service; a --server's worker batches as its "
             "MOTIONLEARN_BATCH_RUNS says", 2)
    if batch is None:  # batches by default (the networks' lanes full, docs/benchmarks.md); a server batches as it says
        batch = 1 if server else 0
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
        say(f"--carry {folder}: " + (", ".join(e.protocol for e in found.values()) + " carried (the same spec: "
                                     "not run again)" if found else "no protocol of this study with the same spec"))
    todo = [s for s in specs if s.to_json() not in carried]
    total = sum(planned_runs(s) for s in todo)
    say(f"reproducing {len(todo)} protocol(s), {total} runs: {', '.join(s.protocol for s in todo) or 'none'}"
        + (f"; overrides {overrides}" if overrides else "; the source's parameters"))

    @contextmanager
    def service() -> Iterator[str]:
        if server:
            yield server
        else:
            with embedded_service(data_dir or out / "data", out / "serve.log", num_cpus, say, batch_runs=batch) as url:
                yield url

    done: dict[str, ExperimentEntry] = {}   # spec.to_json() -> entry, as each experiment ends
    env = environment(ROOT)
    earlier = earlier_protocols(out)  # the figures of a report already there, before the partial writes

    def meta_now() -> dict[str, Any]:
        return {
            "command": command_line(runs, seed, [s.protocol for s in specs], sets, server, out, retry_failed,
                                    all_protocols=not protocols and not more_names, local=local, batch=batch,
                                    carry=[str(c) for c in carry], data_dir=data_dir),
            "service": ("none: this machine's process pool (--local"
                        + (f", --batch-runs {batch})" if batch != 1 else ")") if local
                        else server or f"embedded (motionlearn serve, data in {data_dir or out / 'data'}"
                        + (f", --batch-runs {batch})" if batch != 1 else ")")),
            "runs": runs,
            "seed": seed,
            "set": overrides,
            "protocols": [s.protocol for s in specs],
            "experiment_ids": {e.protocol: e.experiment_id for e in [*carried.values(), *done.values()]},
            "wall_seconds": time.monotonic() - started,
            "pending": [s.protocol for s in specs if s.to_json() not in carried and s.to_json() not in done],
        }

    def finished_so_far() -> list[ExperimentEntry]:
        return [carried.get(s.to_json()) or done[s.to_json()] for s in specs
                if s.to_json() in carried or s.to_json() in done]

    def on_entry(entry: ExperimentEntry) -> None:
        """The report so far, rewritten as each protocol ends: what finished survives an interruption, or the
        loss of the service's data, in OUT (``--carry OUT`` takes it up again)."""
        done[json.dumps(entry.spec, sort_keys=True, separators=(",", ":"))] = entry  # = its spec's to_json()
        if meta_now()["pending"]:
            write_report(finished_so_far(), out, meta_now(), env, reuse=not redraw, earlier=earlier)

    failed = False
    # SIGTERM / SIGHUP end the command like Ctrl-C, so the embedded service is still stopped gracefully
    previous = {sig: signal.signal(sig, signal.default_int_handler) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        if local and todo:
            run_study_locally(todo, num_cpus, batch, say, on_entry=on_entry)
        elif todo:
            with service() as url, Client(url, token, timeout=60.0) as client:
                client.health()

                def on_finished(spec: ExperimentSpec, info: dict[str, Any], reused: bool) -> None:
                    nonlocal failed
                    with err.status(f"fetching {spec.protocol}'s runs (and artifacts)", spinner="dots"):
                        on_entry(fetch_entry(client, spec, info, reused))
                    failed = failed or info["status"] != "succeeded"

                run_study(client, todo, retry_failed=retry_failed, console=err, out=say, on_finished=on_finished)
    except KeyboardInterrupt:
        kept = f"; the protocols that finished are in {out / 'REPORT.md'}" if done else ""
        if local:
            say("interrupted: a --local study keeps no run in flight; without --local the service keeps "
                f"finished experiments{kept}")
            raise typer.Exit(130) from None
        say(f"interrupted: the experiments already submitted are kept; run the same command again to resume{kept}")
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

    entries = finished_so_far()
    meta = meta_now()
    del meta["pending"]
    with err.status("drawing the figures and writing the report", spinner="dots"):
        report, data = write_report(entries, out, meta, env, reuse=not redraw, earlier=earlier)
    for entry in entries:
        typer.echo(f"{entry.protocol}\t{entry.experiment_id or 'local'}\t{entry.status}\t"
                   f"{'carried' if entry.carried_from else 'reused' if entry.reused else 'computed'}\t"
                   f"{entry.wall_seconds if entry.wall_seconds is not None else float('nan'):.1f} s")
    say(f"report: {report} ({sum(len(e.figures) for e in entries)} figures), numbers: {data}; "
        f"{time.monotonic() - started:.1f} s")
    if failed:
        fail("some experiments did not succeed (see the report)")
