"""One study driver for ``reproduce`` and ``ablate``: their experiments run on a backend, this machine's process
pool (``LocalBackend``) or a motionlearn service (``ServiceBackend``: a ``--server``, or an embedded ``motionlearn
serve`` with its data in OUT/data or ``--data-dir``), and each one's end reaches the command as a ``Finished``,
whose results (``results()``: the numbers; ``entry()``: the report's entry, artifacts included) it reads the same
way from either. ``open_backend`` picks and opens the backend from the commands' shared options, refusing a bad
combination before any work; ``study_errors`` turns an interruption, the API's refusal or a lost connection into
a one-line message and an exit code, the same for both commands.

Through a service each experiment is submitted with the idempotency key
``reproduce-<sha256 of its canonical spec JSON>``, so the same command again gets the same experiments back:
finished ones are not recomputed, interrupted ones continue (an embedded service stopped by Ctrl-C hands its runs
in flight back to the queue, with their checkpoints). ``--retry-failed`` resubmits an experiment that failed or
was cancelled under the next key of a chain (``...-retry1``, ``...-retry2``).
"""

from __future__ import annotations

import hashlib
import signal
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator, Protocol, Sequence

import typer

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


class StudyError(RuntimeError):
    """A problem that ends the command with a message (not a traceback)."""


# ------------------------------------------------------------------ one experiment through a service


SERVICE_PACKAGES = ("ray", "fastapi", "sqlalchemy")
"""The service's packages, recorded in a study's environment beside the science's
(``motionlearn.report.environment.PACKAGES``)."""


def idempotency_key(spec: ExperimentSpec, retry: int = 0) -> str:
    """``reproduce-<sha256 of the canonical spec JSON>`` (``-retryN`` for the N-th resubmission)."""
    digest = hashlib.sha256(spec.to_json().encode()).hexdigest()
    return KEY_PREFIX + digest + (f"-retry{retry}" if retry else "")


def planned_runs(spec: ExperimentSpec) -> int:
    from motionlearn.study.experiment import plan  # start-up time, as above

    return len(plan(spec)) * spec.runs


DATA_DIR_HELP = (
    "the embedded service's data folder (default: OUT/data): e.g. ./data, the one `motionlearn serve` "
    "uses, so that `list` and the dashboard see the study's experiments (with that service stopped; "
    "while it runs, give --server instead)"
)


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
def embedded_service(
    data_dir: Path,
    log_path: Path,
    num_cpus: int | None = None,
    say: Callable[[str], None] = lambda _: None,
    batch_runs: int = 1,
) -> Iterator[str]:
    """``motionlearn serve`` in a subprocess on a free loopback port (data in ``data_dir``); yields its URL.

    ``services.serve_process`` with this shell's environment (limits, plug-ins...), in its own session, so
    that a Ctrl-C here reaches it once, from us: it stops gracefully and hands its runs in flight back to
    the queue (resumed by the next invocation).
    """
    from services.serve_process import ServeError, serve_process  # start-up time: httpx

    try:
        with serve_process(
            data_dir.parent,
            data_dir=data_dir,
            log=log_path,
            num_cpus=num_cpus,
            batch_runs=batch_runs,
            inherit_env=True,
            new_session=True,
            start_timeout=START_TIMEOUT,
            stop_timeout=90,
            say=say,
        ) as served:
            yield served.url
    except ServeError as exc:
        raise StudyError(f"the embedded service failed: {exc}") from None


def submit(client: Client, spec: ExperimentSpec, key: str) -> tuple[dict[str, Any], bool]:
    """POST /experiments with the key: (the experiment's body, True if this request created it)."""
    response = client._check(
        client.http.post("/experiments", json=spec.model_dump(mode="json"), headers={"Idempotency-Key": key})
    )
    return response.json(), response.status_code == 202


def submit_study_experiment(client: Client, spec: ExperimentSpec, retry_failed: bool) -> tuple[dict[str, Any], bool]:
    """The study's experiment for ``spec``: the existing one (same key) or a new one; (GET body, reused)."""
    retry = 0
    while True:
        created, fresh = submit(client, spec, idempotency_key(spec, retry))
        info, _ = client.experiment(created["id"])
        if info is None:  # no ETag was sent, so the server always answers with a body
            raise StudyError(f"experiment {created['id']}: the service answered without a body")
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
        "groups": [
            {**g, "metrics": {k: _nan(v) for k, v in g.get("metrics", {}).items()}} for g in detail.get("groups") or []
        ],
        "histories": {k: [_nan(v) for v in vs] for k, vs in (detail.get("histories") or {}).items()},
        "records": detail.get("records") or {},
    }
    return RunResult.from_json(data, artifacts)


def download_artifact(client: Client, run_id: str, name: str, meta: dict[str, Any]) -> bytes:
    response = client._check(client.http.get(meta["url"]))
    data = response.content
    digest = hashlib.sha256(data).hexdigest()
    if meta.get("sha256") and digest != meta["sha256"]:
        raise StudyError(f"run {run_id}: artifact {name} has sha256 {digest}, the server states {meta['sha256']}")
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
        artifacts = {
            name: download_artifact(client, run["id"], name, meta)
            for name, meta in (detail.get("artifacts") or {}).items()
        }
        key = (int(run["cell_index"]), int(run["run_index"]))
        results[key] = rebuild_result(detail, artifacts)
        if run.get("wall_seconds") is not None:
            seconds[key] = float(run["wall_seconds"])
    return make_entry(
        spec,
        results,
        experiment_id=info["id"],
        status=info["status"],
        created_at=info.get("created_at"),
        finished_at=info.get("finished_at"),
        wall_seconds=wall_seconds(info),
        run_seconds=seconds,
        reused=reused,
        error=info.get("error"),
    )


# ------------------------------------------------------------------ following a study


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


def drained(info: dict[str, Any]) -> bool:
    """Nothing of the experiment left in the queue: every run claimed (``runs_queued`` 0), or it has ended."""
    return info["status"] in TERMINAL or info["progress"]["runs_queued"] == 0


def next_ahead(followed: int, bodies: Sequence[dict[str, Any]], count: int) -> int | None:
    """The index of the experiment to submit ahead next, or None (the lookahead's decision, without I/O).

    ``bodies``: the latest GET bodies of the experiment being followed (index ``followed``) and of those already
    submitted ahead of it, in order (``followed + 1`` ...); ``count``: the study's experiments. The next one is
    submitted once every one of these leaves nothing queued (``drained``), so that the service has work queued
    for as long as the study has experiments left to submit; never beyond the last.
    """
    following = followed + len(bodies)
    return following if following < count and all(drained(body) for body in bodies) else None


def look_ahead(
    client: Client,
    specs: list[ExperimentSpec],
    followed: int,
    info: dict[str, Any],
    ahead: dict[int, tuple[dict, bool]],
    latest: dict[int, dict],
    retry_failed: bool,
) -> None:
    """One step of the lookahead, while experiment ``followed`` (``info``: its latest body) runs: the experiments
    submitted ahead polled, in order, one GET each (none for an ended one: it changes no more; none after one
    that still has runs queued: nothing is submitted then; none at all once every experiment is submitted), then
    as many submitted as ``next_ahead`` says (``ahead[k]``: the submission, as ``submit_study_experiment``
    returned it; ``latest[k]``: its latest body)."""
    if followed + 1 + len(ahead) >= len(specs):
        return  # every experiment submitted: nothing left to decide
    bodies = [info]
    for k in sorted(ahead):
        body = latest[k]
        if body["status"] not in TERMINAL and all(drained(b) for b in bodies):
            polled, _ = client.experiment(body["id"])
            body = latest[k] = polled if polled is not None else body
        bodies.append(body)
    while (index := next_ahead(followed, bodies, len(specs))) is not None:
        ahead[index] = submit_study_experiment(client, specs[index], retry_failed)
        latest[index] = ahead[index][0]
        bodies.append(latest[index])


def follow_study(
    client: Client,
    specs: list[ExperimentSpec],
    *,
    retry_failed: bool = False,
    console: Any = None,
    out: Callable[[str], None] = print,
    on_finished: Callable[[ExperimentSpec, dict, bool], None] | None = None,
) -> list[tuple[ExperimentSpec, dict, bool]]:
    """Submit (or find again) and follow each experiment in turn; returns (spec, final GET body, reused).
    ``on_finished(spec, body, reused)`` is called as each one ends (before the next is followed).

    The next experiment is submitted as soon as every run of the current one has been claimed (none
    queued), not when it ends: the cores its last runs leave free take the next one's runs instead of
    idling until the slowest run ends. So the walls of neighbouring experiments overlap a little. The
    lookahead goes on past the next one: while the current one runs, one more is submitted whenever every
    experiment submitted ahead leaves nothing queued too (all its runs claimed, or it ended: ``next_ahead``),
    so that an experiment ahead that drains, or ends, before the current one does not leave cores idle. The
    experiments submitted ahead are polled (a plain GET each) at most once per long-poll of the current one
    (``WAIT_SECONDS``), and only while it has none queued. When its turn comes, an experiment submitted ahead is
    followed from that submission (its ``reused`` as the submission found it).
    """
    # start-up time: rich's progress bar once the study runs
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn

    totals = [planned_runs(s) for s in specs]
    finished: list[tuple[ExperimentSpec, dict, bool]] = []
    ahead: dict[int, tuple[dict, bool]] = {}  # experiments submitted before their turn
    latest: dict[int, dict] = {}  # their latest GET bodies (the lookahead's)
    done_before = 0.0
    interactive = console is not None and console.is_terminal
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TaskProgressColumn(),
        TimeElapsedColumn(),
        console=console,
        disable=not interactive,
        transient=False,
    ) as bar:
        task = bar.add_task("reproduce", total=sum(totals))
        for i, (spec, total) in enumerate(zip(specs, totals)):
            head = f"[{i + 1}/{len(specs)}] {spec.protocol}"
            info, reused = ahead.pop(i) if i in ahead else submit_study_experiment(client, spec, retry_failed)
            latest.pop(i, None)
            etag = None
            if not interactive:
                out(f"{head}: experiment {info['id']} ({'reused, ' if reused else ''}{info['status']}, {total} runs)")
            last_done, last_line = info["progress"]["runs_done"], time.monotonic()
            while True:
                bar.update(
                    task, completed=done_before + _fraction_running(info), description=f"{head} · {_running_text(info)}"
                )
                if info["status"] in TERMINAL:
                    break
                if i + 1 < len(specs) and info["progress"]["runs_queued"] == 0:
                    look_ahead(client, specs, i, info, ahead, latest, retry_failed)
                if (
                    not interactive
                    and info["progress"]["runs_done"] != last_done
                    and time.monotonic() - last_line >= LOG_EVERY_SECONDS
                ):  # logs: a line now and then
                    out(f"{head}: {_running_text(info)}")
                    last_done, last_line = info["progress"]["runs_done"], time.monotonic()
                body, etag = client.experiment(info["id"], wait=WAIT_SECONDS, etag=etag)
                info = body if body is not None else info
            done_before += info["progress"]["runs_total"]
            bar.update(task, completed=done_before)
            wall = wall_seconds(info)
            line = (
                f"{head}: {info['status']}, {info['progress']['runs_succeeded']}/{info['progress']['runs_total']} "
                f"runs succeeded, wall {wall:.1f} s"
                if wall is not None
                else f"{head}: {info['status']}"
            )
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


# ------------------------------------------------------------------ the backends


@dataclass
class Finished:
    """One experiment of a study at its end, on either backend."""

    spec: ExperimentSpec
    status: str
    experiment_id: str | None
    wall_seconds: float | None
    finished_at: str | None
    reused: bool
    error: str | None
    _results: Callable[[], dict[tuple[int, int], RunResult]] = field(repr=False)
    _entry: Callable[[], ExperimentEntry] = field(repr=False)

    @property
    def succeeded(self) -> bool:
        return self.status == "succeeded"

    def results(self) -> dict[tuple[int, int], RunResult]:
        """Every succeeded run's RunResult, (cell, run) -> result (through a service: without artifacts)."""
        return self._results()

    def entry(self) -> ExperimentEntry:
        """The report's entry of the experiment: its runs' results with their artifacts, summarized."""
        return self._entry()


class Backend(Protocol):
    """Where a study's experiments run: ``run`` calls ``on_finished`` as each ends, in the specs' order or as
    they end, and returns when all have."""

    local: bool

    def run(self, specs: list[ExperimentSpec], on_finished: Callable[[Finished], None]) -> None: ...


@dataclass
class LocalBackend:
    """This machine's process pool (``motionlearn.study.runner``): ``batch`` 0 every run of every experiment in
    one queue (runs with the same networks share the engines' lanes), otherwise each experiment in turn with
    ``batch`` runs of a cell trained together. Nothing is stored: an interrupted study starts again."""

    workers: int | None
    batch: int
    say: Callable[[str], None] = print
    local: bool = True

    def run(self, specs: list[ExperimentSpec], on_finished: Callable[[Finished], None]) -> None:
        # start-up time: the pool and the report once the study runs
        from motionlearn.report.study_report import make_entry
        from motionlearn.study.runner import run_experiment, run_study

        heads = [f"[{i + 1}/{len(specs)}] {spec.protocol}" for i, spec in enumerate(specs)]
        last = [time.monotonic()]

        def on_run_done(i: int, done: int, total: int) -> None:
            if done == total or time.monotonic() - last[0] >= LOG_EVERY_SECONDS:
                last[0] = time.monotonic()
                self.say(f"{heads[i]}: {done}/{total} runs done")

        def finished(i: int, outcome: Any) -> None:
            self.say(f"{heads[i]}: succeeded, {len(outcome.results)} runs, wall {outcome.wall_seconds:.1f} s")
            spec, results = specs[i], outcome.results
            on_finished(
                Finished(
                    spec=spec,
                    status="succeeded",
                    experiment_id=None,
                    wall_seconds=outcome.wall_seconds,
                    finished_at=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                    reused=False,
                    error=None,
                    _results=lambda: results,
                    _entry=lambda: make_entry(
                        spec,
                        results,
                        experiment_id=None,
                        status="succeeded",
                        wall_seconds=outcome.wall_seconds,
                        reused=False,
                    ),
                )
            )

        if self.batch == 0:
            self.say(
                f"{len(specs)} experiments, {sum(planned_runs(spec) for spec in specs)} runs on this machine in "
                "one queue (runs with the same networks trained together)"
            )
            run_study(specs, workers=self.workers, on_run_done=on_run_done, on_experiment_done=finished)
            return
        for i, spec in enumerate(specs):
            self.say(
                f"{heads[i]}: {planned_runs(spec)} runs on this machine"
                + (f", batches of {self.batch}" if self.batch != 1 else "")
            )

            def ran(done: int, total: int, i: int = i) -> None:
                on_run_done(i, done, total)

            outcome = run_experiment(spec, workers=self.workers, batch=self.batch, on_run_done=ran)
            finished(i, outcome)


def fetch_results(client: Client, info: dict[str, Any]) -> dict[tuple[int, int], RunResult]:
    """Every succeeded run's result, without artifacts (the numbers alone)."""
    results = {}
    for run in client.runs(info["id"]):
        if run["status"] == "succeeded":
            results[(int(run["cell_index"]), int(run["run_index"]))] = rebuild_result(client.run(run["id"]), {})
    return results


@dataclass
class ServiceBackend:
    """A motionlearn service: each experiment submitted (or found again by its key) and followed in turn, the
    next ones submitted ahead while every one submitted leaves nothing queued (``follow_study``)."""

    client: Client
    retry_failed: bool
    console: Any
    say: Callable[[str], None] = print
    local: bool = False

    def run(self, specs: list[ExperimentSpec], on_finished: Callable[[Finished], None]) -> None:
        client = self.client

        def ended(spec: ExperimentSpec, info: dict[str, Any], reused: bool) -> None:
            on_finished(
                Finished(
                    spec=spec,
                    status=info["status"],
                    experiment_id=info["id"],
                    wall_seconds=wall_seconds(info),
                    finished_at=info.get("finished_at"),
                    reused=reused,
                    error=info.get("error"),
                    _results=lambda: fetch_results(client, info),
                    _entry=lambda: fetch_entry(client, spec, info, reused),
                )
            )

        follow_study(
            client, specs, retry_failed=self.retry_failed, console=self.console, out=self.say, on_finished=ended
        )


def backend_batch(
    batch: int | None, server: str | None, local: bool, data_dir: Path | None, fail: Callable[..., None]
) -> tuple[int, Path | None]:
    """The commands' shared options checked before any work: (runs trained together, the data dir)."""
    if local and server:
        fail("--local runs on this machine: give it without --server", 2)
    data_dir = checked_data_dir(data_dir, server, local, fail)
    if batch is not None and server:
        fail(
            "--batch-runs applies to --local and to the embedded service; a --server's worker batches as its "
            "MOTIONLEARN_BATCH_RUNS says",
            2,
        )
    if batch is None:  # batches by default (the networks' lanes full, docs/benchmarks.md); a server batches as it says
        batch = 1 if server else 0
    return batch, data_dir


@contextmanager
def open_backend(
    *,
    local: bool,
    server: str | None,
    data_dir: Path,
    log_path: Path,
    num_cpus: int | None,
    batch: int,
    token: str | None,
    retry_failed: bool,
    console: Any,
    say: Callable[[str], None],
) -> Iterator[Backend]:
    """The backend the options name, open for the study: the pool, the ``--server``, or an embedded service
    (data in ``data_dir``, its log in ``log_path``) stopped gracefully when the study ends."""
    if local:
        yield LocalBackend(num_cpus, batch, say)
        return
    from services.client import Client  # start-up time: httpx once the study runs

    @contextmanager
    def service() -> Iterator[str]:
        if server:
            yield server
        else:
            with embedded_service(data_dir, log_path, num_cpus, say, batch_runs=batch) as url:
                yield url

    with service() as url, Client(url, token, timeout=60.0) as client:
        client.health()
        yield ServiceBackend(client, retry_failed, console, say)


@contextmanager
def study_errors(
    fail: Callable[..., None], say: Callable[[str], None], *, local: bool, server: str | None, kept: Callable[[], str]
) -> Iterator[None]:
    """A study's ending in words: Ctrl-C, SIGTERM or SIGHUP (``kept()``: where what finished is), the API's
    refusal (exit 2 on a 422), a lost connection or a ``StudyError``; the embedded service is still stopped
    gracefully, since SIGTERM and SIGHUP end the command as Ctrl-C does."""
    import httpx  # start-up time: the HTTP client once the study runs

    from services.client import ApiError, format_detail

    previous = {sig: signal.signal(sig, signal.default_int_handler) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    except KeyboardInterrupt:
        if local:
            say(f"interrupted: a --local study keeps no run in flight{kept()}")
        else:
            say(
                f"interrupted: the experiments already submitted are kept by the service{kept()}; run the same "
                "command again to resume"
            )
        raise typer.Exit(130) from None
    except ApiError as exc:
        fail(format_detail(exc.detail), 2 if exc.status_code == 422 else 1)
    except httpx.TransportError as exc:
        fail(
            f"cannot reach the motionlearn API at {server or 'the embedded service'} ({exc.__class__.__name__}: {exc})"
        )
    except StudyError as exc:
        fail(str(exc))
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
