"""compose.yaml, Dockerfile and .dockerignore, checked without a Docker engine (none runs here).

What is checked: the compose file parses (YAML merge keys and ``${VAR:-default}`` interpolation as
compose does them) into the services docs/deploy.md describes, with their dependencies, health
checks, ports, the one data volume and the Ray environment; every command (service commands, health
checks, the image's CMD) names an executable and subcommand that exist here, with options their
``--help`` lists; every environment variable is one that services.settings (or Ray, numba, Python,
pip) reads; the Dockerfile's COPY sources exist and survive .dockerignore, and what ``pip install .``
packs includes the files the service reads at run time. When the ``check_jsonschema`` package is
installed, the file is also validated against the Compose Specification's JSON Schema it vendors.

The slow test runs the compose services' own commands as processes on this machine (a Ray head, one
Ray worker, the queue worker's node and the queue worker, the migration, the API: the host names
replaced by 127.0.0.1 and the ports by free ones) and sends an experiment through them.

What is not done here: building the image, pulling python:3.11-slim, installing torch from the CPU
index, running containers, compose's own parsing, networking between containers (name resolution,
a raylet per container), a volume's ownership; see docs/deploy.md.
"""

from __future__ import annotations

import fnmatch
import functools
import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "compose.yaml"
DOCKERFILE = ROOT / "Dockerfile"
DOCKERIGNORE = ROOT / ".dockerignore"
BIN = Path(sys.executable).parent
SERVICES = {"ray-head", "ray-worker", "migrate", "api", "worker"}
DATA_VOLUME = "motionlearn-data"


# ------------------------------------------------------------------ compose, read as compose reads it

_VAR = re.compile(r"\$\$|\$\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?[-?])([^}]*))?\}|\$([A-Za-z_][A-Za-z0-9_]*)")


def interpolate(value: Any, env: dict[str, str]) -> Any:
    """Compose's variable substitution: ${VAR}, ${VAR:-default}, ${VAR-default}, ${VAR:?err}, $VAR, $$."""
    if isinstance(value, dict):
        return {interpolate(k, env): interpolate(v, env) for k, v in value.items()}
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if not isinstance(value, str):
        return value

    def sub(match: re.Match) -> str:
        if match.group(0) == "$$":
            return "$"
        name = match.group(1) or match.group(4)
        op, arg = match.group(2), match.group(3) or ""
        got = env.get(name)
        if op == ":-":
            return got if got else arg
        if op == "-":
            return got if got is not None else arg
        if op in (":?", "?") and not got:
            raise ValueError(f"{name}: {arg}")
        return got or ""

    return _VAR.sub(sub, value)


@functools.lru_cache(maxsize=1)
def _raw() -> dict[str, Any]:
    return yaml.safe_load(COMPOSE.read_text())


def compose(env: dict[str, str] | None = None) -> dict[str, Any]:
    """The compose file with its variables resolved from ``env`` (default: none set, so the defaults)."""
    return interpolate(_raw(), env or {})


def service_env(service: dict[str, Any]) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) if "=" in item else (item, "") for item in env)
    return {k: "" if v is None else str(v) for k, v in env.items()}


def commands(command: Any) -> list[list[str]]:
    """The argv of each program a compose ``command`` / healthcheck ``test`` / Dockerfile CMD runs."""
    argv = shlex.split(command) if isinstance(command, str) else [str(a) for a in command]
    if argv and argv[0] == "CMD":
        argv = argv[1:]
    elif argv and argv[0] == "CMD-SHELL":
        argv = ["sh", "-c", argv[1]]
    if argv[:2] == ["sh", "-c"]:
        out = []
        for part in re.split(r"\s*&&\s*", argv[2]):
            words = shlex.split(part)
            out.append(words[1:] if words[0] == "exec" else words)
        return out
    return [argv]


def published(service: dict[str, Any]) -> list[tuple[str, str, str]]:
    """(host ip, host port, container port) of each published port (short syntax)."""
    out = []
    for spec in service.get("ports", []):
        parts = str(spec).split(":")
        if len(parts) == 3:
            out.append((parts[0], parts[1], parts[2]))
        elif len(parts) == 2:
            out.append(("0.0.0.0", parts[0], parts[1]))
        else:
            out.append(("0.0.0.0", "", parts[0]))
    return out


def option_value(argv: list[str], name: str) -> str | None:
    for i, arg in enumerate(argv):
        if arg == name and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith(name + "="):
            return arg.split("=", 1)[1]
    return None


@functools.lru_cache(maxsize=1)
def _dockerfile() -> tuple[tuple[str, str], ...]:
    instructions, pending = [], ""
    for line in DOCKERFILE.read_text().splitlines():
        stripped = line.strip()
        if not pending and (not stripped or stripped.startswith("#")):
            continue
        if stripped.startswith("#"):
            continue
        if stripped.endswith("\\"):
            pending += stripped[:-1] + " "
            continue
        full = (pending + stripped).strip()
        pending = ""
        instruction, _, args = full.partition(" ")
        instructions.append((instruction.upper(), args.strip()))
    return tuple(instructions)


def dockerfile() -> list[tuple[str, str]]:
    return list(_dockerfile())


def dockerfile_env() -> dict[str, str]:
    env = {}
    for instruction, args in dockerfile():
        if instruction == "ENV":
            for word in shlex.split(args):
                key, _, value = word.partition("=")
                env[key] = value
    return env


def test_compose_has_the_services_from_one_image():
    doc = compose()
    assert set(doc["services"]) == SERVICES
    images = {name: (s.get("image"), json.dumps(s.get("build"), sort_keys=True)) for name, s in doc["services"].items()}
    assert len(set(images.values())) == 1, images  # one image: the Ray cluster and its driver run the same Ray
    service = doc["services"]["api"]
    assert service["build"]["context"] == "." and (ROOT / service["build"]["dockerfile"]) == DOCKERFILE
    for name, s in doc["services"].items():
        assert s.get("init") is True, f"{name}: tini as PID 1 forwards SIGTERM and reaps Ray's processes"
        assert "container_name" not in s, f"{name}: a fixed container name prevents --scale"


def test_ray_head_and_scalable_ray_workers():
    services = compose()["services"]
    head, worker = services["ray-head"], services["ray-worker"]
    (argv,) = commands(head["command"])
    assert argv[:2] == ["ray", "start"] and "--head" in argv and "--block" in argv
    port = option_value(argv, "--port")
    assert port == "6379"
    assert option_value(argv, "--num-cpus") == "0"  # the head coordinates; runs go to the workers
    assert commands(head["healthcheck"]["test"])[0][:2] == ["ray", "status"]
    assert option_value(commands(head["healthcheck"]["test"])[0], "--address") == f"ray-head:{port}"

    (argv,) = commands(worker["command"])
    assert argv[:2] == ["ray", "start"] and "--block" in argv and "--head" not in argv
    assert option_value(argv, "--address") == f"ray-head:{port}"
    assert option_value(argv, "--num-cpus") == "1"
    assert option_value(compose({"RAY_WORKER_CPUS": "4"})["services"]["ray-worker"]["command"], "--num-cpus") == "4"
    assert worker["depends_on"]["ray-head"]["condition"] == "service_healthy"
    assert not worker.get("ports"), "a scaled service cannot publish a fixed host port"
    for name in ("ray-head", "ray-worker", "worker"):  # every Ray node: an object store in /dev/shm
        assert services[name].get("shm_size"), name


def test_migration_runs_once_before_api_and_worker():
    services = compose()["services"]
    migrate = services["migrate"]
    assert commands(migrate["command"]) == [["motionlearn", "db", "upgrade"]]
    assert migrate["restart"] == "no"
    for name in ("api", "worker"):
        assert services[name]["depends_on"]["migrate"]["condition"] == "service_completed_successfully", name
    assert services["worker"]["depends_on"]["ray-head"]["condition"] == "service_healthy"


def test_api_binds_inside_publishes_on_loopback_and_checks_healthz():
    api = compose()["services"]["api"]
    (argv,) = commands(api["command"])
    assert argv[:2] == ["motionlearn", "api"]
    assert option_value(argv, "--host") == "0.0.0.0"  # inside the container; the host side is below
    port = option_value(argv, "--port")
    ((host_ip, host_port, container_port),) = published(api)
    assert (host_ip, host_port, container_port) == ("127.0.0.1", "8000", port)
    exposed = compose({"MOTIONLEARN_PUBLISH": "0.0.0.0:9000"})["services"]["api"]
    assert published(exposed) == [("0.0.0.0", "9000", port)]
    (check,) = commands(api["healthcheck"]["test"])
    assert check[:2] == ["python", "-c"] and f"http://127.0.0.1:{port}/healthz" in check[2]
    env = service_env(api)
    assert env["MOTIONLEARN_API_TOKEN"] == ""
    assert (
        service_env(compose({"MOTIONLEARN_API_TOKEN": "s3cret"})["services"]["api"])["MOTIONLEARN_API_TOKEN"]
        == "s3cret"
    )


def test_queue_worker_joins_the_ray_head():
    services = compose()["services"]
    worker = services["worker"]
    steps = commands(worker["command"])
    assert steps[-1] == ["motionlearn", "worker"]
    # a Ray driver needs a raylet on its own host: the container joins as a node without CPUs first
    assert steps[0][:2] == ["ray", "start"] and option_value(steps[0], "--num-cpus") == "0"
    head_port = option_value(commands(services["ray-head"]["command"])[0], "--port")
    assert option_value(steps[0], "--address") == f"ray-head:{head_port}"
    assert service_env(worker)["RAY_ADDRESS"] == f"ray-head:{head_port}"


def test_one_named_volume_for_the_database_mounted_by_api_worker_and_migrate_only():
    doc = compose()
    assert list(doc["volumes"]) == [DATA_VOLUME]
    mounts = {}
    for name, service in doc["services"].items():
        for volume in service.get("volumes", []):
            source, target = str(volume).split(":")[:2]
            assert source == DATA_VOLUME, f"{name}: {volume} (only the named volume; no bind mounts)"
            mounts[name] = target
    assert set(mounts) == {"migrate", "api", "worker"}
    for name, target in mounts.items():
        assert service_env(doc["services"][name])["MOTIONLEARN_DATA_DIR"] == target, name


def test_ray_runs_without_auth_only_inside_the_private_network():
    services = compose()["services"]
    for name in ("ray-head", "ray-worker", "worker"):
        env = service_env(services[name])
        assert env["RAY_AUTH_MODE"] == "disabled" and env["RAY_USAGE_STATS_ENABLED"] == "0", name
    assert service_env(compose({"RAY_AUTH_MODE": "token"})["services"]["ray-head"])["RAY_AUTH_MODE"] == "token"
    for name, service in services.items():
        for host_ip, _host_port, container_port in published(service):
            assert host_ip == "127.0.0.1", f"{name} publishes {container_port} beyond the host's loopback"
            assert container_port not in ("6379", "10001"), f"{name}: Ray's GCS / client port must stay private"


# ------------------------------------------------------------------ environment variables are read by someone


def settings_env_names() -> set[str]:
    from services.settings import Settings

    prefix = Settings.model_config["env_prefix"]
    names = set()
    for name, field in Settings.model_fields.items():
        alias = field.validation_alias
        names.add(alias if isinstance(alias, str) else f"{prefix}{name}".upper())
    return names


@functools.lru_cache(maxsize=None)
def _package_mentions(package: str, literal: str) -> bool:
    import importlib.util

    root = Path(importlib.util.find_spec(package).origin).parent
    needle = literal.encode()
    return any(needle in path.read_bytes() for path in root.rglob("*.py"))


def env_is_read(name: str) -> bool:
    from services.worker.ray_runner import EXTRA_PROTOCOLS_ENV

    if name.startswith("MOTIONLEARN_") or name == "RAY_ADDRESS":
        return name in settings_env_names() | {EXTRA_PROTOCOLS_ENV}
    if name.startswith(("PYTHON", "PIP_")):  # CPython's and pip's own, documented by them
        return name in {
            "PYTHONDONTWRITEBYTECODE",
            "PYTHONUNBUFFERED",
            "PIP_NO_CACHE_DIR",
            "PIP_DISABLE_PIP_VERSION_CHECK",
        }
    for prefix, package in (("RAY_", "ray"), ("NUMBA_", "numba")):
        if name.startswith(prefix):
            return _package_mentions(package, f'"{name}"')
    return False


def test_every_environment_variable_is_read_by_the_code():
    names = set(dockerfile_env())
    for service in compose()["services"].values():
        names |= set(service_env(service))
    unread = sorted(n for n in names if not env_is_read(n))
    assert not unread, f"nobody reads {unread}"


def test_settings_take_the_compose_environment(monkeypatch):
    from services.settings import Settings

    services = compose({"MOTIONLEARN_API_TOKEN": "tok"})["services"]
    for name in ("api", "worker", "migrate"):
        for key in [k for k in os.environ if k.startswith("MOTIONLEARN_") or k == "RAY_ADDRESS"]:
            monkeypatch.delenv(key)
        for key, value in {**dockerfile_env(), **service_env(services[name])}.items():
            monkeypatch.setenv(key, value)
        settings = Settings()
        assert settings.db_url == "sqlite:////data/motionlearn.sqlite", name
        if name == "api":
            assert settings.api_token == "tok" and settings.protect_reads is False
        if name == "worker":
            assert settings.ray_address == "ray-head:6379"


# ------------------------------------------------------------------ every command exists, with its options


@functools.lru_cache(maxsize=None)
def help_text(program: str, *subcommand: str) -> str:
    if program == "motionlearn":
        argv = [sys.executable, "-m", "services.cli.main", *subcommand, "--help"]
    elif program == "ray":
        argv = [str(BIN / "ray"), *subcommand, "--help"]
    else:
        raise AssertionError(f"unknown program {program}")
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        "COLUMNS": "200",
        "NO_COLOR": "1",
        "RAY_AUTH_MODE": "disabled",
        "RAY_USAGE_STATS_ENABLED": "0",
    }
    done = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, f"{' '.join(argv)}: {done.stdout}{done.stderr}"
    return done.stdout


def check_command(argv: list[str], where: str) -> None:
    program = argv[0]
    if program == "python":
        assert argv[1] == "-c", where
        compile(argv[2], where, "exec")
        return
    assert program in ("motionlearn", "ray"), f"{where}: unexpected executable {program}"
    subcommand = []
    for word in argv[1:]:
        if word.startswith("-"):
            break
        subcommand.append(word)
    assert subcommand, f"{where}: {argv} names no subcommand"
    text = help_text(program, *subcommand)
    for word in argv[1 + len(subcommand) :]:
        if word.startswith("--"):
            option = word.split("=", 1)[0]
            assert re.search(rf"(?<![\w-]){re.escape(option)}(?![\w-])", text), (
                f"{where}: {program} {' '.join(subcommand)} has no option {option}"
            )


def all_commands() -> list[tuple[str, list[str]]]:
    found = []
    for name, service in compose()["services"].items():
        for argv in commands(service["command"]):
            found.append((f"{name}.command", argv))
        if "healthcheck" in service:
            for argv in commands(service["healthcheck"]["test"]):
                found.append((f"{name}.healthcheck", argv))
    for instruction, args in dockerfile():
        if instruction == "CMD":
            found.append(("Dockerfile CMD", json.loads(args)))
    return found


@pytest.mark.parametrize("where,argv", all_commands(), ids=lambda v: v if isinstance(v, str) else " ".join(v)[:40])
def test_every_command_exists_with_its_options(where, argv):
    check_command(argv, where)


def test_compose_file_matches_the_compose_specification():
    """The Compose Specification's JSON Schema, as vendored by check-jsonschema (skipped without it)."""
    jsonschema = pytest.importorskip("jsonschema")
    check_jsonschema = pytest.importorskip(
        "check_jsonschema",
        reason="pip install check-jsonschema to validate compose.yaml against the Compose Specification's JSON Schema",
    )
    path = Path(check_jsonschema.__file__).parent / "builtin_schemas" / "vendor" / "compose-spec.json"
    schema = json.loads(path.read_text())
    validator = jsonschema.validators.validator_for(schema)(schema)
    errors = sorted(validator.iter_errors(_raw()), key=lambda e: list(e.path))
    assert not errors, "\n".join(f"{'.'.join(map(str, e.path))}: {e.message}" for e in errors)


# ------------------------------------------------------------------ the Dockerfile and its context


def expanded_runs() -> list[str]:
    args: dict[str, str] = {}
    runs = []
    for instruction, text in dockerfile():
        if instruction == "ARG":
            key, _, value = text.partition("=")
            args[key] = value
        elif instruction == "RUN":
            runs.append(re.sub(r"\$\{(\w+)\}|\$(\w+)", lambda m: args.get(m.group(1) or m.group(2), m.group(0)), text))
    return runs


def makefile_torch_pin() -> str:
    (pin,) = set(re.findall(r"torch==([\w.+]+)", (ROOT / "Makefile").read_text()))
    return pin


def test_dockerfile_base_torch_cpu_then_the_package():
    instructions = dockerfile()
    assert instructions[0] == ("FROM", "python:3.11-slim")
    runs = expanded_runs()
    torch_step = next(i for i, r in enumerate(runs) if "torch==" in r)
    torch_run = runs[torch_step].replace('"', "")
    assert "--index-url https://download.pytorch.org/whl/cpu" in torch_run
    assert f"torch=={makefile_torch_pin()}" in torch_run.split(), "the same torch pin as the Makefile"
    package_step = next(
        i for i, r in enumerate(runs) if re.search(r"""pip install ['"]?\.(\[service\])?['"]?(\s|$)""", r)
    )
    assert "[service]" in runs[package_step], "the image runs the service: the package's service extra"
    assert package_step > torch_step, "torch from the CPU index first, so that `pip install .` keeps it"


def test_dockerfile_runs_as_a_user_owning_the_data_dir():
    instructions = dockerfile()
    users = [args for instruction, args in instructions if instruction == "USER"]
    assert users and users[-1] not in ("root", "0"), "the image must not run as root"
    user = users[-1]
    setup = " ".join(expanded_runs())
    assert re.search(rf"useradd\b[^&]*\b{user}\b", setup) and "--create-home" in setup
    data_dir = dockerfile_env()["MOTIONLEARN_DATA_DIR"]
    assert f"mkdir -p {data_dir}" in setup and f"chown {user}:{user} {data_dir}" in setup
    assert [i for i, _ in instructions].index("USER") > max(
        i for i, (inst, _) in enumerate(instructions) if inst == "RUN" and "pip install" in _
    )


def dockerignore_patterns() -> list[tuple[bool, re.Pattern]]:
    patterns = []
    for line in DOCKERIGNORE.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        negate = line.startswith("!")
        pattern = line.lstrip("!").strip("/")
        regex = ""
        i = 0
        while i < len(pattern):
            if pattern.startswith("**/", i):
                regex += "(?:.*/)?"
                i += 3
            elif pattern.startswith("**", i):
                regex += ".*"
                i += 2
            elif pattern[i] == "*":
                regex += "[^/]*"
                i += 1
            elif pattern[i] == "?":
                regex += "[^/]"
                i += 1
            else:
                regex += re.escape(pattern[i])
                i += 1
        patterns.append((negate, re.compile(regex + "$")))
    return patterns


def ignored(relative: str) -> bool:
    """Docker's .dockerignore rule: a pattern matches a path or one of its parents; the last match wins."""
    parts = relative.strip("/").split("/")
    result = False
    for negate, regex in dockerignore_patterns():
        if any(regex.match("/".join(parts[:n])) for n in range(1, len(parts) + 1)):
            result = not negate
    return result


def copy_sources() -> list[str]:
    sources = []
    for instruction, args in dockerfile():
        if instruction in ("COPY", "ADD"):
            words = [w for w in shlex.split(args) if not w.startswith("--")]
            assert not any(w.startswith("--from") for w in shlex.split(args))
            sources += words[:-1]
    return sources


def test_copy_sources_exist_and_survive_dockerignore():
    sources = copy_sources()
    assert sources
    for source in sources:
        assert (ROOT / source).exists(), f"COPY {source}: no such file in the build context"
        assert not ignored(source), f"COPY {source} is excluded by .dockerignore"
    # what the build needs is in the context; caches and local state are not
    assert not ignored("motionlearn/study/protocols/base.py") and not ignored("migrations/versions/0001_initial.py")
    assert not ignored("services/api/static/index.html")
    for path in (
        ".venv/bin/python",
        ".git/HEAD",
        "data/motionlearn.sqlite",
        "motionlearn/__pycache__/x.pyc",
        "motionlearn/__pycache__/backprop._train_kernel-381.py311.1.nbc",
        "tests/services/api/test_api.py",
    ):
        assert ignored(path), f"{path} should not be sent to the Docker daemon"


def test_copies_cover_what_the_package_build_needs():
    """`pip install .` in the image sees only the copied files: pyproject's readme and every package."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    copied = {Path(s).as_posix().rstrip("/") for s in copy_sources()}
    assert "pyproject.toml" in copied and project["project"]["readme"] in copied
    for pattern in project["tool"]["setuptools"]["packages"]["find"]["include"]:
        top = pattern.rstrip("*").rstrip(".")
        assert top in copied, f"package {pattern} is not copied into the image"


def _package_data_globs() -> dict[str, list[str]]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return project["tool"]["setuptools"].get("package-data", {})


def _packed(relative: str, globs: dict[str, list[str]]) -> bool:
    """Would setuptools put this non-Python file of a package into the wheel (package-data globs)?"""
    path = Path(relative)
    for package, patterns in globs.items():
        base = Path(*package.split(".")) if package != "*" else None
        candidates = [base] if base is not None else list(path.parents)
        for root in candidates:
            if root is None or root == Path("."):
                continue
            try:
                inner = path.relative_to(root).as_posix()
            except ValueError:
                continue
            if any(
                fnmatch.fnmatch(inner, p) or (p.startswith("**/") and fnmatch.fnmatch(inner, p[3:])) for p in patterns
            ):
                return True
    return False


def test_the_installed_package_holds_every_runtime_file():
    """`pip install .` (not editable) packs .py files and package-data only: the image gets nothing else.

    The files the service reads at run time: Alembic's migrations and the dashboard's static files."""
    globs = _package_data_globs()
    missing = []
    for top in ("motionlearn", "services", "migrations"):
        for path in sorted((ROOT / top).rglob("*")):
            relative = path.relative_to(ROOT).as_posix()
            if path.is_dir() or path.suffix in (".py", ".pyc", ".nbi", ".nbc") or "__pycache__" in relative:
                continue
            if not _packed(relative, globs):
                missing.append(relative)
    assert not missing, (
        f"not in the wheel (so not in the image): {missing}; add them to "
        "[tool.setuptools.package-data] in pyproject.toml"
    )


# ------------------------------------------------------------------ the compose commands, run as processes here


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class _Process:
    """One service's command in its own session (process group), so that it and its children can be ended."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], folder: Path) -> None:
        self.name = name
        self.log_path = folder / f"{name}.log"
        self._log = self.log_path.open("w")
        self.proc = subprocess.Popen(
            argv, env=env, cwd=folder, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True
        )

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")[-4000:]

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 40.0) -> int | None:
        if self.alive():
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                pass
        return self.proc.poll()

    def kill_group(self) -> None:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(self.proc.pid, sig)  # the group of this session's leader: its pid
            except ProcessLookupError:
                break
            time.sleep(1.0)
        if self.alive():
            self.proc.wait(timeout=10)
        self._log.close()


def _until(what: str, check, timeout: float, processes: list[_Process]) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        got = check()
        if got:
            return got
        for p in processes:
            assert p.alive(), f"{p.name} exited while waiting for {what}:\n{p.log()}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}:\n" + "\n".join(
            f"--- {p.name}\n{p.log()}" for p in processes
        )
        time.sleep(0.5)


@pytest.mark.slow
def test_the_compose_services_commands_run_an_experiment_here(tmp_path):
    """The services' own commands and environments (defaults), as processes on this machine: ray-head:6379 ->
    127.0.0.1:<free port>, the API's 0.0.0.0:8000 -> 127.0.0.1:<free port>, /data -> a temporary folder.
    Each Ray node also gets a temp dir and free ports of its own (several clusters may run on this machine)."""
    from motionlearn.study.runner import run_experiment
    from motionlearn.core.spec import ExperimentSpec
    from services.api.schemas import finite

    services = compose()["services"]
    gcs, api_port = _free_port(), _free_port()
    data = tmp_path / "data"
    shims = tmp_path / "bin"
    shims.mkdir()
    shim = shims / "motionlearn"  # the image's console script; here the package is not installed
    shim.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m services.cli.main "$@"\n')
    shim.chmod(0o755)
    # A container starts with none of this process's MOTIONLEARN_* or RAY_* variables: importing
    # services.worker here (other tests do) sets Ray's local-cluster variables in os.environ, and
    # RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 makes `ray start --address` refuse to join ("Multi-node Ray
    # clusters are not supported"). Only what compose.yaml and the Dockerfile set reaches the services.
    base_env = {k: v for k, v in os.environ.items() if not k.startswith(("MOTIONLEARN_", "RAY_"))}
    base_env.update({k: v for k, v in dockerfile_env().items() if k.startswith("RAY_")})
    base_env.update(
        PATH=f"{shims}{os.pathsep}{BIN}{os.pathsep}{os.environ.get('PATH', '')}", PYTHONPATH=str(ROOT)
    )  # Ray workers import motionlearn from the tree (the image installs it)

    def local(word: str) -> str:
        word = word.replace("ray-head:6379", f"127.0.0.1:{gcs}").replace("--port=6379", f"--port={gcs}")
        word = word.replace("127.0.0.1:8000", f"127.0.0.1:{api_port}").replace("0.0.0.0", "127.0.0.1")
        return str(data) if word == "/data" else word

    node_count = 0

    def local_argv(argv: list[str]) -> list[str]:
        nonlocal node_count
        out = [local(w) for w in argv]
        if out[:2] == ["ray", "start"]:
            node_count += 1
            temp = Path(f"/tmp/mlc{os.getpid()}-{node_count}")  # Ray's socket paths must stay short
            out += [
                f"--temp-dir={temp}",
                f"--dashboard-agent-listen-port={_free_port()}",
                f"--metrics-export-port={_free_port()}",
            ]
            if "--head" in out:
                out = [w for w in out if not w.startswith("--dashboard-port")]
                out += [f"--dashboard-port={_free_port()}", f"--ray-client-server-port={_free_port()}"]
        if "--port" in out and out[out.index("--port") + 1] == "8000":  # motionlearn api --port 8000
            out[out.index("--port") + 1] = str(api_port)
        return out

    def argv_of(name: str) -> list[str]:
        steps = [local_argv(a) for a in commands(services[name]["command"])]
        if len(steps) == 1:
            return steps[0]
        return [
            "sh",
            "-c",
            " && ".join(("exec " if i == len(steps) - 1 else "") + shlex.join(s) for i, s in enumerate(steps)),
        ]

    def env_of(name: str) -> dict[str, str]:
        env = {**base_env, **{k: local(v) for k, v in service_env(services[name]).items()}}
        return env

    def healthy(name: str) -> bool:
        (argv,) = [local_argv(a) for a in commands(services[name]["healthcheck"]["test"])]
        done = subprocess.run(argv, env=env_of(name), capture_output=True, text=True, timeout=60)
        return done.returncode == 0

    running: list[_Process] = []

    def start(name: str) -> _Process:
        p = _Process(name, argv_of(name), env_of(name), tmp_path)
        running.append(p)
        return p

    def log_of(name: str) -> str:
        return next(p.log() for p in running if p.name == name)

    try:
        migrate = subprocess.run(
            argv_of("migrate"), env=env_of("migrate"), capture_output=True, text=True, timeout=120, cwd=tmp_path
        )
        assert migrate.returncode == 0, migrate.stdout + migrate.stderr
        assert (data / "motionlearn.sqlite").exists()

        start("ray-head")
        _until("the ray-head health check", lambda: healthy("ray-head"), 180, running)
        start("ray-worker")
        status_argv = local_argv(commands(services["ray-head"]["healthcheck"]["test"])[0])

        def worker_cpu() -> bool:
            out = subprocess.run(status_argv, env=env_of("ray-head"), capture_output=True, text=True, timeout=60)
            return out.returncode == 0 and re.search(r"/1\.0 CPU", out.stdout) is not None

        _until("the ray-worker's CPU in `ray status`", worker_cpu, 180, running)
        start("worker")
        start("api")
        _until("the api health check", lambda: healthy("api"), 120, running)

        url = f"http://127.0.0.1:{api_port}"
        spec = {"protocol": "haea-grid", "runs": 2, "seed": 11}
        with httpx.Client(base_url=url, timeout=60) as http:
            created = http.post("/experiments", json=spec)
            assert created.status_code == 202, created.text
            experiment_id = created.json()["id"]
            info = None
            deadline = time.monotonic() + 180
            while time.monotonic() < deadline:
                info = http.get(f"/experiments/{experiment_id}", params={"wait": 10}).json()
                if info["status"] in ("succeeded", "failed", "cancelled"):
                    break
            assert info["status"] == "succeeded", json.dumps(info)[:2000] + "\n" + log_of("worker")
            served = http.get(f"/experiments/{experiment_id}/results").json()
            owners = {r["owner"] for r in http.get(f"/experiments/{experiment_id}/runs").json()["items"]}
        local_summary = run_experiment(ExperimentSpec(**spec), workers=1).summary
        expected = json.loads(json.dumps(finite(local_summary)))
        assert {k: v for k, v in served.items() if k not in ("experiment_id", "status", "complete")} == expected
        assert len(owners) == 1  # one queue worker ran them all
    finally:
        codes = {}
        for p in reversed(running):  # api, queue worker, Ray worker, Ray head: as `docker compose down`
            codes[p.name] = p.stop()
        for p in running:
            p.kill_group()
        for n in range(1, node_count + 1):
            shutil.rmtree(f"/tmp/mlc{os.getpid()}-{n}", ignore_errors=True)
    assert codes.get("api") == 0 and codes.get("worker") == 0, codes  # both stop cleanly on SIGTERM
