"""The machine and software a report was computed on: package versions (from their metadata, so nothing
is imported), the CPU, the memory, the commit (``environment``)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

PACKAGES = ("numpy", "numba", "torch", "pydantic", "matplotlib", "motionlearn")
"""The science's packages; whoever ran the study adds its own (``environment(packages=...)``: the service's)."""


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        pass
    if package == "motionlearn":  # a source checkout that is not pip-installed: its pyproject's version
        try:
            import tomllib

            data = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())
            return f"{data['project']['version']} (source checkout)"
        except (OSError, ValueError, KeyError):
            return None
    return None


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_gib() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) / 2**20, 1)
    except (OSError, ValueError, IndexError):
        pass
    return None


def _git(repo: Path, *args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def environment(repo: Path | None = None, packages: tuple[str, ...] = ()) -> dict[str, Any]:
    """Software versions (``PACKAGES`` and ``packages``), the git commit (if the code is a checkout) and the
    machine."""
    repo = repo or Path(__file__).resolve().parents[2]
    commit = _git(repo, "rev-parse", "HEAD")
    dirty = None
    if commit is not None:
        status = _git(repo, "status", "--porcelain", "--untracked-files=no")
        dirty = bool(status) if status is not None else None
    return {
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "packages": {name: _version(name) for name in dict.fromkeys((*PACKAGES, *packages))},
        "git_commit": commit,
        "git_dirty": dirty,
        "os": f"{platform.system()} {platform.release()}",
        "cpu_model": _cpu_model(),
        "cores": os.cpu_count(),
        "memory_gib": _memory_gib(),
        "executable": sys.executable,
    }
