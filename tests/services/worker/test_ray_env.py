"""Ray's environment is the product's business: every command works from a shell with no RAY_* variable.

services/worker/ray_env.py sets what Ray reads at import time before Ray is imported: a local cluster
without token authentication, every socket on 127.0.0.1; a cluster (RAY_ADDRESS) with Ray's token
authentication as the cluster has it. Checked in fresh interpreters (the mode is fixed when Ray loads),
with ``motionlearn serve`` and with ``motionlearn worker`` joining a token-authenticated cluster.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from services.serve_process import free_port

ROOT = Path(__file__).resolve().parents[3]
CLI = [sys.executable, "-m", "services.cli.main"]
SMALL = {"protocol": "haea-grid", "runs": 1, "seed": 3, "set": {"haea.generations": 3}}


def no_ray_env(**extra: str) -> dict[str, str]:
    """This environment without any RAY_* (nor MOTIONLEARN_*) variable: a fresh user's shell."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("RAY_", "MOTIONLEARN_"))}
    env["PYTHONPATH"] = str(ROOT)
    env.update(extra)
    return env


def python(code: str, env: dict[str, str]) -> dict:
    """Run ``code`` in a fresh interpreter; it prints one JSON line last."""
    done = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


PROBE = """
import json, os
import services.worker  # arranges Ray's environment
from services.worker import ray_env
keys = ("RAY_AUTH_MODE", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "RAY_USAGE_STATS_ENABLED")
print(json.dumps({"env": {k: os.environ.get(k) for k in keys}, "mode": ray_env.auth_mode()}))
"""


def test_a_local_cluster_gets_its_environment_before_ray_is_imported():
    got = python(PROBE, no_ray_env())
    assert got == {
        "env": {"RAY_AUTH_MODE": "disabled", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"},
        "mode": "disabled",
    }


def test_a_cluster_keeps_token_authentication_and_the_users_choice_wins():
    remote = python(PROBE, no_ray_env(RAY_ADDRESS="10.1.2.3:6379"))
    assert remote == {
        "env": {"RAY_AUTH_MODE": None, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": None, "RAY_USAGE_STATS_ENABLED": "0"},
        "mode": "token",
    }
    chosen = python(PROBE, no_ray_env(RAY_AUTH_MODE="token", RAY_USAGE_STATS_ENABLED="1"))
    assert chosen["env"]["RAY_AUTH_MODE"] == "token" and chosen["env"]["RAY_USAGE_STATS_ENABLED"] == "1"
    assert chosen["mode"] == "token"


def test_an_address_given_later_takes_back_the_local_defaults():
    """``motionlearn worker --ray-address``: the package's import prepared a local cluster, the option says
    otherwise before Ray is imported."""
    got = python(
        """
import json, os
import services.worker
from services.worker import ray_env
ray_env.prepare("10.1.2.3:6379")
print(json.dumps({"mode": ray_env.auth_mode(), "auth": os.environ.get("RAY_AUTH_MODE")}))
""",
        no_ray_env(),
    )
    assert got == {"mode": "token", "auth": None}


def test_ray_imported_first_is_a_clear_error_not_a_token_mismatch():
    got = python(
        """
import json
import ray  # before services.worker: Ray loaded with its own default (token auth)
from services.settings import Settings
from services.worker import ray_env, ray_runner
try:
    ray_runner.connect(Settings(ray_address=None))
    print(json.dumps({"error": None}))
except ray_env.RayEnvironmentError as exc:
    print(json.dumps({"error": str(exc)}))
""",
        no_ray_env(),
    )
    assert "ray was imported before services.worker.ray_env.prepare()" in got["error"]
    assert "RAY_AUTH_MODE" in got["error"]


def _wait_healthy(url: str, proc: subprocess.Popen, log: Path, timeout: float = 180) -> None:
    deadline = time.monotonic() + timeout
    while True:
        assert proc.poll() is None, f"exited {proc.returncode}:\n{log.read_text()[-4000:]}"
        try:
            if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        assert time.monotonic() < deadline, log.read_text()[-4000:]
        time.sleep(0.3)


def _run_small_experiment(url: str) -> dict:
    with httpx.Client(base_url=url, timeout=60) as http:
        created = http.post("/experiments", json=SMALL)
        assert created.status_code == 202, created.text
        eid = created.json()["id"]
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            info = http.get(f"/experiments/{eid}", params={"wait": 10}).json()
            if info["status"] in ("succeeded", "failed", "cancelled"):
                return info
        raise AssertionError(f"experiment {eid} not finished: {info}")


def _stop(proc: subprocess.Popen, sig: int = signal.SIGINT) -> int:
    """Stop a process this test started in its own session, then anything left of its group (by its id)."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    return proc.returncode


@pytest.mark.slow
def test_serve_works_with_no_ray_variable(tmp_path):
    """The README's `motionlearn serve` on a fresh shell: /healthz answers and an experiment succeeds."""
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log = tmp_path / "serve.log"
    with log.open("w") as out:
        proc = subprocess.Popen(
            [*CLI, "serve", "--port", str(port), "--data-dir", str(tmp_path / "data"), "--num-cpus", "1"],
            env=no_ray_env(),
            cwd=tmp_path,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        _wait_healthy(url, proc, log)
        info = _run_small_experiment(url)
        assert info["status"] == "succeeded", info
    finally:
        code = _stop(proc)
    text = log.read_text()
    assert code == 0, text[-4000:]
    assert "Traceback" not in text and "AuthenticationError" not in text, text[-4000:]
    assert "local Ray, 1 CPUs" in text


_TOKEN_HEAD = r"""
import signal, sys
import ray
info = ray.init(address="local", num_cpus=1, include_dashboard=False)
print("RAY_HEAD_ADDRESS", info.address_info["gcs_address"], flush=True)
signal.sigwait({signal.SIGTERM, signal.SIGINT})
ray.shutdown()
"""


@pytest.mark.slow
def test_worker_joins_a_token_cluster_with_its_token_and_says_why_without(tmp_path):
    """A Ray cluster with token authentication on (on 127.0.0.1): `motionlearn worker` with the token from
    RAY_AUTH_TOKEN_PATH runs the queue; without a token it exits 1 with one clear line, no traceback."""
    token = secrets.token_hex(32)
    token_file = tmp_path / "ray_token"
    token_file.write_text(token)
    home = tmp_path / "home"  # no ~/.ray/auth_token of this machine's user may stand in for the token
    home.mkdir()
    head_log = tmp_path / "head.log"
    with head_log.open("w") as out:
        head = subprocess.Popen(
            [sys.executable, "-c", _TOKEN_HEAD],
            cwd=tmp_path,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env=no_ray_env(
                HOME=str(home),
                RAY_AUTH_MODE="token",
                RAY_AUTH_TOKEN=token,
                RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0",
                RAY_USAGE_STATS_ENABLED="0",
            ),
        )
    procs: list[subprocess.Popen] = []
    try:
        deadline = time.monotonic() + 180
        while not (match := re.search(r"RAY_HEAD_ADDRESS (\S+)", head_log.read_text())):
            assert head.poll() is None and time.monotonic() < deadline, head_log.read_text()[-3000:]
            time.sleep(0.2)
        address = match.group(1)
        data = tmp_path / "data"
        subprocess.run(
            [*CLI, "db", "upgrade", "--data-dir", str(data)],
            env=no_ray_env(),
            check=True,
            capture_output=True,
            timeout=120,
        )

        refused = subprocess.run(
            [*CLI, "worker", "--data-dir", str(data), "--ray-address", address],
            env=no_ray_env(HOME=str(home)),
            capture_output=True,
            text=True,
            timeout=180,
        )
        assert refused.returncode == 1, refused.stderr[-3000:]
        assert "Traceback" not in refused.stderr, refused.stderr[-3000:]
        error = [line for line in refused.stderr.splitlines() if line.startswith("error: ")]
        assert len(error) == 1 and "requires Ray's token authentication" in error[0], refused.stderr[-3000:]
        assert "RAY_AUTH_TOKEN_PATH" in error[0] and "no token found" in error[0]

        port = free_port()
        logs = {name: tmp_path / f"{name}.log" for name in ("worker", "api")}
        commands = {
            "worker": [*CLI, "worker", "--data-dir", str(data), "--ray-address", address],
            "api": [*CLI, "api", "--data-dir", str(data), "--port", str(port)],
        }
        # the head's node address is 127.0.0.1: without the second variable Ray would look for it on the NIC
        envs = {
            "worker": no_ray_env(
                HOME=str(home), RAY_AUTH_TOKEN_PATH=str(token_file), RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0"
            ),
            "api": no_ray_env(),
        }
        for name, argv in commands.items():
            with logs[name].open("w") as out:
                procs.append(
                    subprocess.Popen(
                        argv, env=envs[name], cwd=tmp_path, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
                    )
                )
        _wait_healthy(f"http://127.0.0.1:{port}", procs[1], logs["api"])
        info = _run_small_experiment(f"http://127.0.0.1:{port}")
        assert info["status"] == "succeeded", (info, logs["worker"].read_text()[-3000:])
        assert "Ray auth mode: token" in logs["worker"].read_text()
    finally:
        for proc in reversed(procs):
            _stop(proc, signal.SIGTERM)
        _stop(head, signal.SIGTERM)
