"""`motionlearn serve` as a child process on a free loopback port: for tests, benchmarks and scripts.

The real thing (uvicorn + queue worker + a local Ray), not an in-process app: the
point of its users is the HTTP path and the process boundary. The child gets a
clean environment (no inherited ``MOTIONLEARN_*`` or ``RAY_ADDRESS``: a local Ray, whose
environment the child arranges itself) plus whatever ``env`` adds, and logs to
``folder/serve.log``. On exit it is stopped with SIGINT (a graceful stop, as
Ctrl-C), killed if it does not stop within ``stop_timeout``.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A loopback port nobody listens on right now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@dataclass
class ServedProcess:
    url: str
    port: int
    process: subprocess.Popen
    log: Path
    data: Path

    def log_text(self) -> str:
        return self.log.read_text(errors="replace")


@contextmanager
def serve_process(folder: Path, *, num_cpus: int = 2, token: str | None = None, env: dict[str, str] | None = None,
                  start_timeout: float = 120.0, stop_timeout: float = 60.0) -> Iterator[ServedProcess]:
    """Start ``motionlearn serve --data-dir folder/data``, wait for ``/healthz``, yield it, stop it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    child_env = {k: v for k, v in os.environ.items() if not k.startswith("MOTIONLEARN_") and k != "RAY_ADDRESS"}
    child_env.update(PYTHONPATH=str(ROOT))   # Ray's environment: the child arranges it (services/worker/ray_env.py)
    if token is not None:
        child_env["MOTIONLEARN_API_TOKEN"] = token
    child_env.update(env or {})
    log_path, data = folder / "serve.log", folder / "data"
    with log_path.open("w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "motionlearn.cli", "serve", "--port", str(port), "--data-dir", str(data),
             "--num-cpus", str(num_cpus), "--log-level", "warning"],
            cwd=folder, env=child_env, stdout=log, stderr=subprocess.STDOUT,
        )
    served = ServedProcess(url=url, port=port, process=proc, log=log_path, data=data)
    try:
        deadline = time.monotonic() + start_timeout
        while True:
            try:
                if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if proc.poll() is not None:
                raise RuntimeError(f"motionlearn serve exited with {proc.returncode}:\n{served.log_text()[-4000:]}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"motionlearn serve not up after {start_timeout:.0f} s:\n{served.log_text()[-4000:]}")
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
