"""The service as real processes, for fault injection: `motionlearn api` / `motionlearn worker` subprocesses
on a SQLite file, a shared local Ray head, kill -9, and the checks every fault test ends with.

Every process is started here in its own session (``start_new_session``), so stopping one also ends
what it started (its process group, by id) and nothing else. Ray keeps to the loopback interface
(``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` makes it bind 127.0.0.1), like every other socket here.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

REPO = Path(__file__).resolve().parents[2]
PYTHON = sys.executable
CLI = [PYTHON, "-m", "services.cli.main"]
LOOPBACK = "127.0.0.1"

RAY_ENV = {
    "RAY_AUTH_MODE": "disabled",
    "RAY_USAGE_STATS_ENABLED": "0",
    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",  # Ray's node address: 127.0.0.1, not the host's interface
}

FAST_QUEUE = {
    "lease_seconds": 3.0,
    "heartbeat_seconds": 0.5,
    "poll_seconds": 0.1,
    "retry_backoff_seconds": 0.2,
    "max_attempts": 12,
}
"""Queue settings of the fault tests: a dead worker's lease expires in 3 s; enough attempts for many kills."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((LOOPBACK, 0))
        return sock.getsockname()[1]


def wait_until(predicate: Callable[[], Any], timeout: float, interval: float = 0.05, what: str = "condition") -> Any:
    """Poll until predicate() is truthy (returned); AssertionError naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(interval)


def write_locked(db_path: Path) -> bool:
    """Some connection holds the database's write lock right now (a zero-timeout BEGIN IMMEDIATE fails)."""
    conn = sqlite3.connect(db_path, timeout=0, isolation_level=None)
    try:
        conn.execute("BEGIN IMMEDIATE")
        conn.execute("ROLLBACK")
        return False
    except sqlite3.OperationalError as exc:
        if "locked" in str(exc) or "busy" in str(exc):
            return True
        raise
    finally:
        conn.close()


def base_env(**extra: str) -> dict[str, str]:
    """The environment of a service process: ours without MOTIONLEARN_*/RAY_ADDRESS, the project importable."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MOTIONLEARN_") and k != "RAY_ADDRESS"}
    env.update(RAY_ENV)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


class Proc:
    """A subprocess in its own session, its output (stdout + stderr) in a log file."""

    def __init__(self, name: str, args: list[str], env: dict[str, str], log_path: Path) -> None:
        self.name, self.args, self.log_path = name, args, log_path
        self._log = open(log_path, "ab")
        self.started = time.monotonic()
        self.popen = subprocess.Popen(
            args,
            env=env,
            cwd=REPO,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.pid = self.popen.pid

    @property
    def alive(self) -> bool:
        return self.popen.poll() is None

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def wait_for_log(self, pattern: str, timeout: float, start: int = 0) -> re.Match:
        """The first match of ``pattern`` in the log past character ``start``; fails early if the process died."""

        def found():
            match = re.compile(pattern).search(self.log(), start)
            if match is None and not self.alive:
                raise AssertionError(
                    f"{self.name} exited ({self.popen.returncode}) before {pattern!r}:\n{self.log()[-3000:]}"
                )
            return match

        return wait_until(found, timeout, 0.05, f"{pattern!r} in the log of {self.name}")

    def kill9(self) -> None:
        """SIGKILL this process alone (a crash): what it started is left to fend for itself."""
        if self.alive:
            os.kill(self.pid, signal.SIGKILL)
        self.popen.wait(30)

    def freeze(self) -> None:
        os.kill(self.pid, signal.SIGSTOP)

    def thaw(self) -> None:
        os.kill(self.pid, signal.SIGCONT)

    def freeze_between_writes(self, db_path: Path, tries: int = 500) -> int:
        """SIGSTOP at a moment this process holds no SQLite write lock; the number of tries it took.

        A process stopped inside a write transaction keeps the database's write lock until it runs
        again or dies, so every other writer (the rescuing worker's claim too) waits for it: a hung
        worker that is hung *between* writes is the case the lease covers (docs/reliability.md)."""
        for attempt in range(1, tries + 1):
            self.freeze()
            if not write_locked(db_path):
                return attempt
            self.thaw()
            time.sleep(0.01)
        raise AssertionError(f"{self.name} held the write lock at each of {tries} freezes")

    def stop(self, timeout: float = 20.0) -> int | None:
        """SIGTERM, wait, then SIGKILL; finally the process group it led (its children), by its id."""
        try:
            if self.alive:
                os.kill(self.pid, signal.SIGCONT)
                os.kill(self.pid, signal.SIGTERM)
                try:
                    self.popen.wait(timeout)
                except subprocess.TimeoutExpired:
                    os.kill(self.pid, signal.SIGKILL)
                    self.popen.wait(30)
        finally:
            try:
                os.killpg(self.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            self._log.close()
        return self.popen.returncode


# ------------------------------------------------------------------ Ray

_HEAD = r"""
import os, signal, sys
import ray
info = ray.init(address="local", num_cpus=int(sys.argv[1]), include_dashboard=False)
print("RAY_HEAD_ADDRESS", info.address_info["gcs_address"], flush=True)
signal.sigwait({signal.SIGTERM, signal.SIGINT})
ray.shutdown()
"""


class RayHead:
    """A local Ray cluster in a process of its own; workers join it with RAY_ADDRESS (fast restarts)."""

    def __init__(self, log_dir: Path, num_cpus: int = 2) -> None:
        self.proc = Proc("ray-head", [PYTHON, "-c", _HEAD, str(num_cpus)], base_env(), log_dir / "ray-head.log")
        match = self.proc.wait_for_log(r"RAY_HEAD_ADDRESS (\S+)", timeout=120)
        self.address = match.group(1)
        assert self.address.startswith(LOOPBACK), self.address

    def task_processes(self, title: str = "ray::execute_task") -> list[int]:
        """Pids of this cluster's Ray worker processes whose title starts with ``title`` (a run executing)."""
        return [pid for pid in descendants(self.proc.pid) if cmdline(pid).startswith(title)]

    @property
    def alive(self) -> bool:
        return self.proc.alive

    def stop(self) -> None:
        self.proc.stop(timeout=30)


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


def descendants(root: int) -> list[int]:
    """Every process below ``root`` (through /proc: children of children...)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(entry.name))
    out, todo = [], [root]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


# ------------------------------------------------------------------ the service


@dataclass
class Service:
    """`motionlearn api` and `motionlearn worker` processes on one SQLite file in ``folder``."""

    folder: Path
    ray_address: str | None = None
    settings: dict[str, Any] = field(default_factory=lambda: dict(FAST_QUEUE))
    extra_env: dict[str, str] = field(default_factory=dict)
    procs: list[Proc] = field(default_factory=list)
    port: int | None = None

    def __post_init__(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        self.db_path = self.folder / "motionlearn.sqlite"
        self.db_url = f"sqlite:///{self.db_path}"
        if not self.db_path.exists():
            from services.store.migrate import upgrade

            upgrade(self.db_url)
        self._count: dict[str, int] = {}

    def env(self, **settings: Any) -> dict[str, str]:
        values = {**self.settings, **settings}
        env = base_env(MOTIONLEARN_DATABASE_URL=self.db_url, **self.extra_env)
        for key, value in values.items():
            if value is not None:
                env[f"MOTIONLEARN_{key.upper()}"] = str(value)
        if self.ray_address:
            env["RAY_ADDRESS"] = self.ray_address
        return env

    def _log(self, name: str) -> Path:
        self._count[name] = self._count.get(name, 0) + 1
        return self.folder / f"{name}-{self._count[name]}.log"

    # ---- processes

    def start_api(self, *args: str, wait: bool = True, **settings: Any) -> Proc:
        self.port = self.port or free_port()
        proc = Proc("api", [*CLI, "api", "--port", str(self.port), *args], self.env(**settings), self._log("api"))
        self.procs.append(proc)
        if wait:

            def healthy():
                if not proc.alive:
                    raise AssertionError(f"the API exited:\n{proc.log()[-3000:]}")
                try:
                    return httpx.get(f"{self.url}/healthz", timeout=2).status_code == 200
                except httpx.HTTPError:
                    return False

            wait_until(healthy, 90, 0.1, "the API to answer /healthz")
        return proc

    def start_worker(self, *args: str, wait: bool = True, **settings: Any) -> Proc:
        cmd = [*CLI, "worker", "--num-cpus", "2", *args]
        proc = Proc("worker", cmd, self.env(**settings), self._log("worker"))
        self.procs.append(proc)
        if wait:
            proc.wait_for_log(r"processing the queue", timeout=120)
        return proc

    @property
    def url(self) -> str:
        return f"http://{LOOPBACK}:{self.port}"

    def stop(self) -> None:
        for proc in reversed(self.procs):
            proc.stop()
        self.procs.clear()

    def logs(self, name: str | None = None) -> str:
        return "\n".join(p.read_text(errors="replace") for p in sorted(self.folder.glob(f"{name or '*'}-*.log")))

    # ---- talking to it

    def submit(self, body: dict[str, Any], **headers: str) -> str:
        response = httpx.post(f"{self.url}/experiments", json=body, headers=headers, timeout=60)
        assert response.status_code in (200, 202), response.text
        return response.json()["id"]

    def store(self):
        from services.store.sqlalchemy_store import SqlAlchemyStore

        return SqlAlchemyStore(self.db_url)

    def sql(self, query: str, *params: Any) -> list[tuple]:
        with connect(self.db_path) as raw:
            return raw.execute(query, params).fetchall()


# ------------------------------------------------------------------ the checks


@contextmanager
def connect(path: Path) -> Iterator[sqlite3.Connection]:
    """A raw connection that is closed on exit.

    ``with sqlite3.connect(...)`` only commits: it does not close. On Python 3.11 the connection also
    sits in a reference cycle (its statement cache wraps it), so it stays open until the garbage
    collector runs. An open connection keeps SQLite's file handles for the database and its -wal/-shm
    in this process. A restore that replaces those files then gives this process "disk I/O error"."""
    raw = sqlite3.connect(path, timeout=30)
    try:
        with raw:
            yield raw
    finally:
        raw.close()


def open_files(path: Path) -> list[str]:
    """Files of ``path`` (the database, -wal, -shm) that this process has open."""
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith(str(path)):
            out.append(target)
    return out


def canonical(data: Any) -> str:
    def default(value: Any) -> Any:
        if hasattr(value, "tolist"):
            return value.tolist()
        raise TypeError(type(value).__name__)

    return json.dumps(data, sort_keys=True, allow_nan=True, default=default)


def fingerprint(result: Any) -> tuple[str, dict[str, str]]:
    """A run result as (canonical JSON, sha256 of every artifact): equal iff bitwise identical."""
    return canonical(result.to_json()), {
        name: hashlib.sha256(data).hexdigest() for name, data in sorted(result.artifacts.items())
    }


def reference_results(spec_body: dict[str, Any]) -> dict[tuple[int, int], tuple[str, dict[str, str]]]:
    """Every run of the spec executed directly in this process, uninterrupted: the figures to match."""
    from motionlearn.study.experiment import execute_run, plan
    from motionlearn.core.spec import ExperimentSpec

    spec = ExperimentSpec.model_validate(spec_body)
    cells = plan(spec)
    return {
        (c.index, r): fingerprint(execute_run(spec, c.index, r, cells=cells)) for c in cells for r in range(spec.runs)
    }


def stored_results(store, experiment_id: str) -> dict[tuple[int, int], tuple[str, dict[str, str]]]:
    out = {}
    for run in store.list_runs(experiment_id):
        stored = store.get_result(run.id)
        if stored is not None:
            out[(run.cell_index, run.run_index)] = fingerprint(stored.result)
    return out


def integrity(db_path: Path) -> dict[str, Any]:
    """PRAGMA integrity_check / foreign_key_check, and every experiment's rows against its cells x runs."""
    with connect(db_path) as raw:
        check = [row[0] for row in raw.execute("PRAGMA integrity_check")]
        foreign = raw.execute("PRAGMA foreign_key_check").fetchall()
        experiments = raw.execute("SELECT id, cells, json_extract(spec, '$.runs') FROM experiments").fetchall()
        counts = dict(raw.execute("SELECT experiment_id, count(*) FROM runs GROUP BY experiment_id").fetchall())
        results = raw.execute("SELECT count(*), count(DISTINCT run_id) FROM run_results").fetchone()
        orphans = raw.execute(
            "SELECT count(*) FROM runs r LEFT JOIN run_results x ON x.run_id = r.id "
            "WHERE (r.status = 'succeeded') != (x.run_id IS NOT NULL)"
        ).fetchone()[0]
    partial = {
        eid: (counts.get(eid, 0), cells * runs)
        for eid, cells, runs in experiments
        if counts.get(eid, 0) != cells * runs
    }
    return {
        "integrity_check": check,
        "foreign_key_check": foreign,
        "experiments": len(experiments),
        "partial": partial,
        "result_rows": results[0],
        "distinct_result_runs": results[1],
        "succeeded_without_result_or_result_without_success": orphans,
    }


def assert_consistent(db_path: Path) -> dict[str, Any]:
    report = integrity(db_path)
    assert report["integrity_check"] == ["ok"], report
    assert report["foreign_key_check"] == [], report
    assert report["partial"] == {}, f"half-written experiments: {report['partial']}"
    assert report["result_rows"] == report["distinct_result_runs"], report  # one result row per run, ever
    assert report["succeeded_without_result_or_result_without_success"] == 0, report
    return report


def grep(text: str, *needles: str) -> dict[str, int]:
    return {needle: text.count(needle) for needle in needles}


def percentile(values: Iterable[float], q: float) -> float:
    data = sorted(values)
    if not data:
        return float("nan")
    k = (len(data) - 1) * q
    lo, hi = int(k), min(int(k) + 1, len(data) - 1)
    return data[lo] + (data[hi] - data[lo]) * (k - lo)


FIGURES_ENV = "MOTIONLEARN_RELIABILITY_FIGURES"


def record(name: str, **figures: Any) -> None:
    """Print the figures of a test (``pytest -s`` shows them) and append them to $MOTIONLEARN_RELIABILITY_FIGURES."""
    line = json.dumps({"test": name, **figures}, default=str)
    print(f"\nFIGURES {line}")
    path = os.environ.get(FIGURES_ENV)
    if path:
        with open(path, "a") as out:
            out.write(line + "\n")
