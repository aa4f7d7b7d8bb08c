"""The suite's schedule on two pytest-xdist workers (make test), used by tests/conftest.py.

Every test is put in the xdist group of its file (what ``--dist loadfile`` does: a module-scoped fixture
is built once), except the folders of GROUPED_FOLDERS, which go whole to one worker. The groups are handed
out slowest first (longest-processing-time order: the last group to start is a short one, so the two
workers end together), from the per-file seconds of an earlier run in tests/durations.json
(``pytest --record-durations tests/durations.json``). A file missing from it counts as 0 s: a stale table
changes only the balance, never which tests run or what they check.
"""

from __future__ import annotations

from pathlib import Path

DURATIONS = Path(__file__).with_name("durations.json")
GROUPED_FOLDERS = {
    "tests/reliability": "its modules share one Ray head (tests/reliability/conftest.py), started once per worker",
}


def file_of(nodeid: str) -> str:
    """The file part of a node id: ``tests/a/test_b.py::test_c[x]`` -> ``tests/a/test_b.py``."""
    return nodeid.split("::", 1)[0]


def group_of(path: str) -> str:
    """The xdist group of a test file: its folder's, for GROUPED_FOLDERS, else the file itself."""
    for folder in GROUPED_FOLDERS:
        if path.startswith(folder + "/"):
            return folder
    return path


def slowest_first(nodeids: list[str], seconds: dict[str, float]) -> list[int]:
    """Indices of ``nodeids`` with the groups in decreasing recorded seconds (a group's are its files' sum);
    the order within a group, and between groups of equal time, is kept (a stable sort)."""
    totals: dict[str, float] = {}
    for path, value in seconds.items():
        totals[group_of(path)] = totals.get(group_of(path), 0.0) + float(value)
    keys = [-totals.get(group_of(file_of(nodeid)), 0.0) for nodeid in nodeids]
    first_seen: dict[str, int] = {}
    for index, nodeid in enumerate(nodeids):
        first_seen.setdefault(group_of(file_of(nodeid)), index)
    return sorted(range(len(nodeids)), key=lambda i: (keys[i], first_seen[group_of(file_of(nodeids[i]))], i))
