"""Every protocol's figures read as publication figures: words in titles, units on axes, sizes.

Each protocol runs a tiny experiment here (reduced sizes, same code paths); its figures are then
checked through the labels ``plotting.save`` writes into each PNG (title, each axis's labels), and
the PNG's own header for its size.
"""

from __future__ import annotations

import json
import struct

import pytest

from motionlearn import glossary
from motionlearn.figures import cell_name
from motionlearn.plotting import plant_text
from motionlearn.protocols import PROTOCOLS
from motionlearn.experiment import execute_run, plan, summarize
from motionlearn.spec import ExperimentSpec, Plant

TINY = {
    "haea-convergence": {"haea.generations": 6},
    "haea-grid": {"haea.generations": 3},
    "haea-robots": {"targets.count": 4, "haea.generations": 3},
}
NN_TINY = {"training.size": 3, "training.test_targets": 10, "network.max_iterations": 40}
SOURCE_PROTOCOLS = [name for name in PROTOCOLS if name in TINY or name.startswith("nn-")
                    or name in ("step-response", "pareto-front")]


def _png_text(path: str) -> tuple[int, int, dict[str, str]]:
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    text, pos = {}, 8
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind = data[pos + 4:pos + 8]
        if kind == b"tEXt":
            key, _, value = data[pos + 8:pos + 8 + length].partition(b"\0")
            text[key.decode("latin-1")] = value.decode("latin-1")
        elif kind == b"iTXt":
            key, _, rest = data[pos + 8:pos + 8 + length].partition(b"\0")
            text[key.decode("latin-1")] = rest[2:].split(b"\0", 2)[2].decode("utf-8")
        pos += 12 + length
    return width, height, text


@pytest.fixture(scope="module")
def computed():
    """name -> (spec, cells, results) of a tiny experiment per protocol."""
    out = {}
    for name in SOURCE_PROTOCOLS:
        protocol = PROTOCOLS[name]
        sets = TINY.get(name, NN_TINY if name.startswith("nn-") else {})
        runs = 1 if protocol.deterministic else 2
        spec = ExperimentSpec(protocol=name, runs=runs, set=sets)
        cells = plan(spec)
        if name.startswith("nn-"):
            cells = cells[:2]  # two robots are enough to draw grouped figures
        results = {(c.index, r): execute_run(spec, c.index, r, cells=cells) for c in cells for r in range(runs)}
        out[name] = (spec, cells, results)
    return out


@pytest.fixture(scope="module")
def drawn(computed, tmp_path_factory):
    out = {}
    for name, (spec, cells, results) in computed.items():
        summary = summarize(spec, results, cells)
        out[name] = PROTOCOLS[name].figures(summary, results, cells, tmp_path_factory.mktemp(name))
    return out


@pytest.mark.parametrize("name", SOURCE_PROTOCOLS)
def test_every_figure_has_words_units_and_size(drawn, name):
    paths = drawn[name]
    assert paths, f"{name} drew no figure"
    units = ("(", "[")
    for path in paths:
        width, height, text = _png_text(path)
        assert width >= 800 and 300 <= height <= 4000, (path, width, height)
        labels = json.loads(text["Description"])
        assert text["Title"].strip(), f"{path}: no title"
        assert "_cell" not in text["Title"] and "{" not in text["Title"], text["Title"]
        assert labels["axes"], path
        assert any(ax["xlabel"] for ax in labels["axes"]), f"{path}: no x label (panels sharing x label the lowest)"
        for ax in labels["axes"]:
            if ax["ylabel"]:
                assert any(u in ax["ylabel"] for u in units), f"{path}: y axis {ax['ylabel']!r} has no unit"
        # no bare code name of a metric as an axis label: the glossary's words come with it
        for ax in labels["axes"]:
            assert ax["ylabel"] not in glossary.GLOSSARY, (path, ax["ylabel"])


def test_overview_figures_by_name(drawn):
    names = {n: sorted(p.rsplit("/", 1)[-1] for p in paths) for n, paths in drawn.items()}
    assert names["haea-grid"] == ["haea_grid_overview.png"]
    assert names["haea-robots"] == ["haea_robots_per_target.png", "haea_robots_summary.png"]
    assert names["step-response"] == ["step_response.png"]
    assert "nn-seeded_threshold.png" in names["nn-seeded"] and "nn-seeded_metrics.png" in names["nn-seeded"]
    meta = _png_text(next(p for p in drawn["nn-seeded"] if p.endswith("_metrics.png")))[2]
    labels = [a["ylabel"] for a in json.loads(meta["Description"])["axes"]]
    assert glossary.lookup("DT_m").axis_label in labels
    step = json.loads(_png_text(drawn["step-response"][0])[2]["Description"])
    assert {a["title"] for a in step["axes"]} == {"plant 4/(s²+5s+4), gain 0.175", "plant 4/(s²+12s+4), gain 0.175"}


def test_words_for_plants_and_cells():
    assert plant_text(Plant()) == "4/(s²+12s+4)"
    assert plant_text({"num": 2.5, "a1": 3.0, "a0": 1.0}) == "2.5/(s²+3s+1)"
    assert cell_name({"robot.joints": 2, "network.hidden": [6, 6], "training.size": 60}) == "2 DOF, hidden [6,6], TS 60"
    assert cell_name({"haea.population": 5, "haea.bits": 8}) == "P 5, B 8"
    assert cell_name({}) == "default"


def test_a_reports_figures_are_drawn_again_from_its_results_json(computed, tmp_path):
    """`motionlearn figures DIR`: the summary figures of a written report, from results.json alone, are the
    report's own (same files, same labels); history figures are left to the runs (reproduce --redraw)."""
    import subprocess
    import sys

    from motionlearn.report import make_entry, redraw_figures, write_report

    entries = [make_entry(spec, results) for spec, _, results in computed.values()]
    write_report(entries, tmp_path / "report", {"runs": 2, "seed": 0}, {"cores": 2, "packages": {}})
    first = {e.protocol: set(e.figures) for e in entries}
    again = redraw_figures(tmp_path / "report", tmp_path / "again")
    assert set(again) == set(first)
    for name, info in again.items():
        assert set(info["drawn"]) <= first[name], (name, info["drawn"], first[name])
        for rel in info["drawn"]:
            old, new = _png_text(str(tmp_path / "report" / rel)), _png_text(str(tmp_path / "again" / rel))
            assert old == new, rel   # size, title and every axis's words
    names = {n: sorted(p.rsplit("/", 1)[-1] for p in info["drawn"]) for n, info in again.items()}
    assert names["haea-grid"] == ["haea_grid_overview.png"]
    assert names["haea-robots"] == ["haea_robots_per_target.png", "haea_robots_summary.png"]
    assert names["nn-seeded"] == ["nn-seeded_metrics.png"] and again["step-response"]["drawn"] == []
    assert "histories" in again["step-response"]["skipped"]
    # the command, and its error for a folder that is no report
    cli = [sys.executable, "-m", "motionlearn.cli", "figures"]
    done = subprocess.run([*cli, str(tmp_path / "report"), "--out", str(tmp_path / "cli"), "-p", "haea-grid"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.startswith("haea-grid: 1 figure(s): figures/haea-grid/"), done.stderr
    assert (tmp_path / "cli" / "figures" / "haea-grid" / "haea_grid_overview.png").is_file()
    missing = subprocess.run([*cli, str(tmp_path / "nothing")], capture_output=True, text=True, timeout=300)
    assert missing.returncode == 2 and "no results.json there" in missing.stderr
