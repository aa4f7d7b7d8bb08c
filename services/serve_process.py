"""`motionlearn serve` as a child process on a free loopback port: the one helper that starts it.

Used by ``motionlearn demo`` and ``motionlearn reproduce`` (the embedded service), by
the tests and by the benchmarks. The real thing (uvicorn + queue worker + a local
Ray), not an in-process app: the point of its users is the HTTP path and the process
boundary.

The child's environment: by default a clean one (no inherited ``MOTIONLEARN_*`` or
``RAY_ADDRESS``: a local Ray, for tests and benchmarks), or with ``inherit_env=True`` the caller's
(less the data-folder variables, which the command line sets), as the CLI commands
want; then the project on ``PYTHONPATH``, plus whatever ``env`` adds (Ray's environment
the child arranges itself: services/worker/ray_env.py). Its output goes to ``log`` (appended), or
to this process's terminal with ``log=None``. ``new_session=True`` puts it in its own
session, so that a Ctrl-C in the terminal reaches it once, from us. On exit it is
stopped with SIGINT (a graceful stop, as Ctrl-C: runs in flight go back to the queue),
killed if it does not stop within ``stop_timeout``.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
HOST = "127.0.0.1"
DATA_ENV = ("MOTIONLEARN_DATA_DIR", "MOTIONLEARN_DATABASE_URL")


class ServeError(RuntimeError):
    """The child exited, or did not answer /healthz in time (the message ends with its log's tail)."""


def free_port(host: str = HOST) -> int:
    """A port on ``host`` nobody listens on right now."""
    with socket.socket() as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


@dataclass
class ServedProcess:
    url: str
    port: int
    process: subprocess.Popen
    log: Path | None
    data: Path

    def log_text(self) -> str:
        return self.log.read_text(errors="replace") if self.log is not None else ""


def serve_command(
    port: int,
    data_dir: Path,
    *,
    host: str = HOST,
    num_cpus: int | None = None,
    batch_runs: int | None = None,
    log_level: str = "warning",
) -> list[str]:
    """The child's command line (``python -m services.cli.main serve ...``)."""
    cmd = [
        sys.executable,
        "-m",
        "services.cli.main",
        "serve",
        "--host",
        host,
        "--port",
        str(port),
        "--data-dir",
        str(data_dir),
        "--log-level",
        log_level,
    ]
    if num_cpus:
        cmd += ["--num-cpus", str(num_cpus)]
    if batch_runs is not None:
        cmd += ["--batch-runs", str(batch_runs)]
    return cmd


def child_environment(
    *, inherit_env: bool = False, token: str | None = None, env: dict[str, str] | None = None
) -> dict[str, str]:
    if inherit_env:
        child = {k: v for k, v in os.environ.items() if k not in DATA_ENV}
    else:
        child = {k: v for k, v in os.environ.items() if not k.startswith("MOTIONLEARN_") and k != "RAY_ADDRESS"}
    # Ray's environment: the child arranges it before it imports Ray (services/worker/ray_env.py)
    child["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(filter(None, (str(ROOT), child.get("PYTHONPATH")))))
    if token is not None:
        child["MOTIONLEARN_API_TOKEN"] = token
    child.update(env or {})
    return child


def _tail(path: Path | None, lines: int = 40) -> str:
    if path is None:
        return ""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


@contextmanager
def serve_process(
    folder: Path,
    *,
    data_dir: Path | None = None,
    log: Path | None | bool = True,
    port: int | None = None,
    num_cpus: int | None = 2,
    batch_runs: int | None = None,
    token: str | None = None,
    env: dict[str, str] | None = None,
    inherit_env: bool = False,
    new_session: bool = False,
    log_level: str = "warning",
    start_timeout: float = 120.0,
    stop_timeout: float = 60.0,
    say: Callable[[str], None] = lambda _: None,
) -> Iterator[ServedProcess]:
    """Start ``motionlearn serve``, wait for ``/healthz``, yield it, stop it.

    ``folder``: its working folder; the data default to ``folder/data`` and the log (``log=True``) to
    ``folder/serve.log``; ``log=None`` or ``False``: the child writes to this process's terminal.
    ``num_cpus``: of its local Ray (None: all). Raises ServeError if it exits or stays silent.
    """
    folder = Path(folder).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    data = Path(data_dir).resolve() if data_dir is not None else folder / "data"
    data.mkdir(parents=True, exist_ok=True)
    log_path = folder / "serve.log" if log is True else (Path(log).resolve() if log else None)
    port = port or free_port()
    url = f"http://{HOST}:{port}"
    cmd = serve_command(port, data, num_cpus=num_cpus, batch_runs=batch_runs, log_level=log_level)
    say(f"starting the embedded service on {url} (data: {data}" + (f", log: {log_path})" if log_path else ")"))
    child_env = child_environment(inherit_env=inherit_env, token=token, env=env)
    if log_path is not None:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        with log_path.open("a") as out:
            proc = subprocess.Popen(
                cmd, cwd=folder, env=child_env, stdout=out, stderr=subprocess.STDOUT, start_new_session=new_session
            )
    else:
        proc = subprocess.Popen(cmd, cwd=folder, env=child_env, start_new_session=new_session)
    served = ServedProcess(url=url, port=port, process=proc, log=log_path, data=data)
    try:
        deadline = time.monotonic() + start_timeout
        while True:
            try:
                if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:  # not listening yet
                pass
            if proc.poll() is not None:
                raise ServeError(f"motionlearn serve exited with status {proc.returncode}:\n{_tail(log_path)}")
            if time.monotonic() > deadline:
                raise ServeError(
                    f"motionlearn serve did not answer on {url} within {start_timeout:.0f} s:\n{_tail(log_path)}"
                )
            time.sleep(0.2)
        yield served
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=stop_timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
