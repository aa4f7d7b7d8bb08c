"""The suite's schedule on two workers (tests/conftest.py): groups slowest first, nothing dropped or split."""

from __future__ import annotations

import json
from pathlib import Path

from suite_schedule import DURATIONS, group_of, slowest_first

IDS = [
    "tests/arm/test_arm.py::test_a",
    "tests/arm/test_arm.py::test_b[1]",
    "tests/reliability/test_crash.py::test_c",
    "tests/search/test_haea.py::test_d",
    "tests/reliability/test_auth.py::test_e",
    "tests/new/test_unknown.py::test_f",
    "tests/search/test_haea.py::test_g",
]


def test_groups_go_slowest_first_and_keep_their_own_order():
    seconds = {"tests/arm/test_arm.py": 5, "tests/reliability/test_crash.py": 4, "tests/reliability/test_auth.py": 3,
               "tests/search/test_haea.py": 6.5}  # fmt: skip
    order = [IDS[i] for i in slowest_first(IDS, seconds)]
    assert order == [
        # tests/reliability is one group: 4 + 3 = 7 s, before haea's 6.5 s; its files in their own order
        "tests/reliability/test_crash.py::test_c",
        "tests/reliability/test_auth.py::test_e",
        "tests/search/test_haea.py::test_d",
        "tests/search/test_haea.py::test_g",
        "tests/arm/test_arm.py::test_a",
        "tests/arm/test_arm.py::test_b[1]",
        "tests/new/test_unknown.py::test_f",  # not in the table: 0 s, last
    ]


def test_without_a_table_the_groups_keep_the_order_of_their_first_test():
    # tests/reliability's second file joins its first; haea's two tests stay together
    assert slowest_first(IDS, {}) == [0, 1, 2, 4, 3, 6, 5]


def test_the_groups():
    assert group_of("tests/reliability/test_fuzz.py") == "tests/reliability"
    assert group_of("tests/reliability_other/test_x.py") == "tests/reliability_other/test_x.py"
    assert group_of("tests/arm/test_arm.py") == "tests/arm/test_arm.py"


def test_the_committed_table_names_test_files_that_exist():
    root = Path(__file__).resolve().parents[1]
    table = json.loads(DURATIONS.read_text())
    assert table and all(isinstance(value, (int, float)) and value >= 0 for value in table.values())
    missing = [name for name in table if not (root / name).is_file()]
    assert not missing, f"tests/durations.json names files that are gone (record it again): {missing}"
