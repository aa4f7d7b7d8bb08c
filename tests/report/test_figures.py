"""Every protocol's figures read as publication figures: words in titles, units on axes, sizes, no text
over other text, shares within [0, 1], no bar hanging below 0.

Each protocol runs a tiny experiment here (reduced sizes, same code paths); its figures are then
checked through the labels ``plotting.save`` writes into each PNG (title, each axis's labels), the
PNG's own header for its size, and, while each figure is saved, matplotlib's renderer: the window
extent of every tick label, axis label, title, legend and text, which no other may overlap.
"""

from __future__ import annotations

import json
import struct

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from motionlearn.core import glossary  # noqa: E402
from motionlearn.study.figures import cell_name  # noqa: E402
from motionlearn.study.plotting import interval, plant_text, unit_label  # noqa: E402
from motionlearn.study.protocols import PROTOCOLS
from motionlearn.study.experiment import execute_run, plan, summarize
from motionlearn.core.spec import ExperimentSpec, Plant

TINY = {
    "haea-convergence": {"haea.generations": 6},
    "haea-grid": {"haea.generations": 3},
    "haea-robots": {"targets.count": 4, "haea.generations": 3},
    "haea-controller": {"targets.count": 2, "haea.generations": 3},
    "level2-sequence": {"haea.generations": 3},
}
NN_TINY = {"training.size": 3, "training.test_targets": 10, "network.max_iterations": 40}
SOURCE_PROTOCOLS = [name for name, p in PROTOCOLS.items() if p.figures is not None]
"""Every protocol that draws figures: the source's and section 7's."""
MAX_WIDTH, MAX_HEIGHT, MAX_ASPECT = 1800, 2000, 3.0
"""Pixels at the figures' 150 dpi (12 x 13.3 inches), and width / height: a page's figure, not a banner."""


def _texts(fig):
    """(what, artist) of every text the figure shows: suptitle, legends, and per axes its titles, axis labels,
    tick labels within the view, offset texts, texts and legend."""
    out = []
    if getattr(fig, "_suptitle", None) is not None and fig._suptitle.get_text():
        out.append(("suptitle", fig._suptitle))
    out += [("figure legend", legend) for legend in fig.legends]
    for n, ax in enumerate(fig.get_axes()):
        if not ax.get_visible():
            continue
        for title in (ax.title, ax._left_title, ax._right_title):
            if title.get_text():
                out.append((f"axes {n} title", title))
        for axis, name in ((ax.xaxis, "x"), (ax.yaxis, "y")):
            if axis.label.get_text():
                out.append((f"axes {n} {name} label", axis.label))
            low, high = sorted(axis.get_view_interval())
            span = (high - low) * 1e-9
            for loc, label in zip(axis.get_ticklocs(), axis.get_ticklabels()):
                if label.get_visible() and label.get_text() and low - span <= loc <= high + span:
                    out.append((f"axes {n} {name} tick {label.get_text()!r}", label))
            if axis.get_offset_text().get_text():
                out.append((f"axes {n} {name} offset", axis.get_offset_text()))
        out += [(f"axes {n} text {t.get_text()!r}", t) for t in ax.texts if t.get_visible() and t.get_text()]
        if ax.get_legend() is not None:
            out.append((f"axes {n} legend", ax.get_legend()))
    return out


def _is_number(text: str) -> bool:
    try:
        float(text.replace("\u2212", "-").replace(",", ""))
    except ValueError:
        return False
    return True


def _categorical(axis) -> bool:
    """Ticks named by words (robots, configurations), not numbers: a label is enough, no unit."""
    texts = [t.get_text() for t in axis.get_ticklabels() if t.get_visible() and t.get_text()]
    return bool(texts) and not all(_is_number(t) for t in texts)


def _label_sources(fig, ax, name: str) -> list:
    """Where an axis's label may be: the axes itself, the axes sharing that axis, and the visible panels of the
    same grid column (x) or row (y): a label written once under a column of panels names all of them."""
    shared = (ax.get_shared_x_axes() if name == "x" else ax.get_shared_y_axes()).get_siblings(ax)
    out = [ax, *shared]
    spec = ax.get_subplotspec()
    if spec is not None:
        for other in fig.get_axes():
            theirs = other.get_subplotspec()
            if (
                other.get_visible()
                and theirs is not None
                and theirs.get_gridspec() is spec.get_gridspec()
                and (
                    (theirs.colspan if name == "x" else theirs.rowspan)
                    == (spec.colspan if name == "x" else spec.rowspan)
                )
            ):
                out.append(other)
    return out


def layout_problems(fig, renderer=None) -> list[str]:
    """What is wrong with a drawn figure: texts overlapping (boxes from the renderer, a pixel of slack), a numeric
    axis with data and no unit in its label (a categorical one needs a label), an empty panel, a share's error
    bar outside [0, 1], a bar below 0. ``renderer``: the one that has just drawn the figure (its draw_event);
    without it the figure is drawn here first."""
    if renderer is None:
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
    problems = []
    boxes = [(what, artist.get_window_extent(renderer)) for what, artist in _texts(fig)]
    boxes = [(what, b) for what, b in boxes if b.width > 0 and b.height > 0]
    for i, (a, box_a) in enumerate(boxes):
        for b, box_b in boxes[i + 1 :]:
            dx = min(box_a.x1, box_b.x1) - max(box_a.x0, box_b.x0)
            dy = min(box_a.y1, box_b.y1) - max(box_a.y0, box_b.y0)
            if dx > 1 and dy > 1:
                problems.append(f"{a} overlaps {b} ({dx:.0f} x {dy:.0f} px)")
    for n, ax in enumerate(fig.get_axes()):
        if not ax.get_visible():
            continue
        if not ax.has_data():
            problems.append(f"axes {n} ({ax.get_title()!r}) is empty")
            continue
        bar = getattr(ax, "_colorbar", None)  # a colorbar has one axis: its long one needs the label and unit
        for name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            if bar is not None and name != ("y" if bar.orientation == "vertical" else "x"):
                continue
            labels = [getattr(s, f"get_{name}label")() for s in _label_sources(fig, ax, name)]
            label = next((t for t in labels if t), "")
            categorical = _categorical(axis)
            if not label:
                problems.append(f"axes {n} ({ax.get_title()!r}): no {name} label")
            elif not categorical and not ("(" in label and label.rstrip().endswith(")")):
                problems.append(f"axes {n}: {name} label {label!r} names no unit")
        if "share, 0" in ax.get_ylabel():
            ys = [y for line in ax.lines for y in np.asarray(line.get_ydata(), dtype=float)]
            ys += [
                y
                for c in ax.collections
                if isinstance(c, LineCollection)
                for seg in c.get_segments()
                for y in np.asarray(seg)[:, 1]
            ]
            ys = [y for y in ys if np.isfinite(y)]
            if ys and (min(ys) < -1e-9 or max(ys) > 1 + 1e-9):
                problems.append(f"axes {n}: a share drawn outside [0, 1] ({min(ys):.3g}..{max(ys):.3g})")
        for patch in ax.patches:
            if isinstance(patch, Rectangle) and (patch.get_height() < 0 or patch.get_y() < 0):
                problems.append(f"axes {n} ({ax.get_ylabel()!r}): a bar hangs below 0")
    return problems


def _png_text(path: str) -> tuple[int, int, dict[str, str]]:
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    text, pos = {}, 8
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        if kind == b"tEXt":
            key, _, value = data[pos + 8 : pos + 8 + length].partition(b"\0")
            text[key.decode("latin-1")] = value.decode("latin-1")
        elif kind == b"iTXt":
            key, _, rest = data[pos + 8 : pos + 8 + length].partition(b"\0")
            text[key.decode("latin-1")] = rest[2:].split(b"\0", 2)[2].decode("utf-8")
        pos += 12 + length
    return width, height, text


@pytest.fixture(scope="module")
def computed():
    """name -> (spec, cells, results) of a tiny experiment per protocol."""
    out = {}
    for name in SOURCE_PROTOCOLS:
        protocol = PROTOCOLS[name]
        sets = TINY.get(name, NN_TINY if name.startswith(("nn-", "level2-learned")) else {})
        runs = 1 if protocol.deterministic else 2
        spec = ExperimentSpec(protocol=name, runs=runs, set=sets)
        cells = plan(spec)
        if name.startswith("nn-"):
            cells = cells[:2]  # two robots are enough to draw grouped figures
        results = {(c.index, r): execute_run(spec, c.index, r, cells=cells) for c in cells for r in range(runs)}
        out[name] = (spec, cells, results)
    return out


@pytest.fixture(scope="module")
def inspected():
    """PNG path -> layout_problems of the figure, recorded by Figure.savefig as each figure is saved."""
    found: dict[str, list[str]] = {}
    original = Figure.savefig

    def savefig(self, fname, *args, **kw):
        # inspected in savefig's own drawing (its last draw_event: the one that writes the file), not in a
        # draw of its own: the figures' drawing is most of this module's time
        seen: list[list[str]] = []
        cid = self.canvas.mpl_connect("draw_event", lambda event: seen.append(layout_problems(self, event.renderer)))
        try:
            return original(self, fname, *args, **kw)
        finally:
            self.canvas.mpl_disconnect(cid)
            found[str(fname)] = seen[-1] if seen else ["savefig drew nothing"]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Figure, "savefig", savefig)
        yield found


@pytest.fixture(scope="module")
def drawn(computed, inspected, tmp_path_factory):
    out = {}
    for name, (spec, cells, results) in computed.items():
        summary = summarize(spec, results, cells)
        out[name] = PROTOCOLS[name].figures(summary, results, cells, tmp_path_factory.mktemp(name))
    return out


@pytest.mark.parametrize("name", SOURCE_PROTOCOLS)
def test_no_text_overlaps_and_every_axis_has_its_unit(drawn, inspected, name):
    """The renderer's boxes of every text of every figure: none overlaps another; each numeric axis with data
    names its unit; no empty panel; shares within [0, 1]; no bar below 0; a page's size."""
    assert drawn[name], f"{name} drew no figure"
    for path in drawn[name]:
        assert path in inspected, path
        assert not inspected[path], (path, inspected[path])
        width, height, _ = _png_text(path)
        assert width <= MAX_WIDTH and height <= MAX_HEIGHT and width / height <= MAX_ASPECT, (path, width, height)


def test_layout_problems_sees_overlaps_missing_units_and_shares_past_1():
    """The checker itself, on figures made wrong on purpose (so a green run above means something)."""
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(4, 2))
    a.plot([0, 1], [0, 1])
    a.set_xlabel("time")  # numeric, no unit
    a.set_ylabel("seeded_success (share, 0\u20131)")
    a.errorbar([0.5], [0.9], yerr=[[0.1], [0.3]])  # a mean ± something past 1
    a.set_title("a long title that runs into its neighbour's title " * 2)
    b.set_title("the neighbour")
    b.bar([0, 1], [-1, 2])
    b.set_xticks([0, 1])
    b.set_xticklabels(["robot", "robot"])
    b.set_ylabel("f_m (no unit)")
    problems = "\n".join(layout_problems(fig))
    plt.close(fig)
    assert "x label 'time' names no unit" in problems
    assert "a share drawn outside [0, 1]" in problems
    assert "axes 0 title overlaps axes 1 title" in problems
    assert "a bar hangs below 0" in problems
    assert "axes 1 (" in problems and "no x label" in problems  # categorical: a label is enough, none is not


def _wrong_figure():
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(4, 2))
    a.plot([0, 1], [0, 1])
    a.set_xlabel("time")  # numeric, no unit
    a.set_title("a long title that runs into its neighbour's title " * 2)
    b.set_title("the neighbour")
    b.bar([0, 1], [-1, 2])
    return fig


def test_the_savefig_inspection_sees_what_a_draw_of_its_own_sees(inspected, tmp_path):
    """`inspected` reads the boxes in savefig's own drawing (bbox_inches="tight", as plotting.save_as): the same
    problems, to the pixel, as layout_problems drawing the same figure itself."""
    import matplotlib.pyplot as plt

    own = _wrong_figure()
    expected = layout_problems(own)
    plt.close(own)
    path = tmp_path / "wrong.png"
    _wrong_figure().savefig(path, bbox_inches="tight")
    assert expected and inspected[str(path)] == expected
    assert any("title overlaps" in p for p in expected) and any("bar hangs below 0" in p for p in expected)


def test_intervals_of_shares_stay_within_0_and_1():
    """A 0/1 share's interval is the Wilson score interval, against scipy's binomtest (an independent
    implementation): within [0, 1], not of zero width at 0 or 1 (the old mean ± std was [1, 1] at 30 of 30 and
    past 1 at 27 of 30 with n small); a grid value that runs must agree on has none; a share of fractions and
    any other metric get the bootstrap interval of the mean, which for large n is the normal one; the fallback
    with only mean, std and n is Wilson for a share and normal otherwise."""
    from scipy.stats import binomtest

    for k, n in ((27, 30), (30, 30), (0, 10), (1, 2), (3, 4)):
        m, low, high = interval([1.0] * k + [0.0] * (n - k), share=True)
        ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert m == pytest.approx(k / n) and low == pytest.approx(ref.low, abs=1e-9), (k, n)
        assert high == pytest.approx(ref.high, abs=1e-9) and 0.0 <= low <= m <= high <= 1.0, (k, n)
    assert interval([1.0] * 30, share=True)[1] == pytest.approx(30 / (30 + 1.959963984540054**2))
    assert interval([1.0] * 4, share=True, exact=True) == (1.0, 1.0, 1.0)
    assert interval([0.0, 1.0], share=True, exact=True)[1:] == pytest.approx(
        tuple(binomtest(1, 2).proportion_ci(method="wilson"))
    )  # runs that disagree: not exact after all
    assert interval([0.7]) == (0.7, 0.7, 0.7)
    m, low, high = interval([0.2, 0.5, 0.9, 0.4], share=True)  # fractions: the bootstrap, within the values
    assert m == pytest.approx(0.5) and 0.2 <= low < m < high <= 0.9
    m, low, high = interval(None, True, mean=0.95, std=0.2, n=4)
    assert m == 0.95 and 0.0 <= low < m < high <= 1.0
    assert interval(None, True, mean=0.95, std=0.2, n=20)[1:] == pytest.approx(  # Wilson: share and n only
        tuple(binomtest(19, 20).proportion_ci(method="wilson"))
    )
    assert interval(None, False, mean=0.95, std=0.2, n=4)[2] == pytest.approx(0.95 + 1.96 * 0.1, abs=1e-4)
    values = np.random.default_rng(1).normal(10.0, 2.0, 400)
    m, low, high = interval(values)
    half = 1.96 * values.std(ddof=1) / np.sqrt(values.size)  # the normal interval, large n
    assert low == pytest.approx(m - half, abs=0.05) and high == pytest.approx(m + half, abs=0.05)
    assert np.isnan(interval([float("nan")])[0])


def test_a_missing_value_is_named_with_why(drawn):
    """haea-grid at 3 DOF: B 8 makes a grid of 2^24 genomes, over the limit, so its grid metrics' panels say so
    in their titles instead of showing empty axes."""
    (path,) = drawn["haea-grid"]
    axes = json.loads(_png_text(path)[2]["Description"])["axes"]
    titles = {a["ylabel"]: a["title"] for a in axes}
    for metric in glossary.GLOSSARY.keys() & {"grid_gap", "grid_best_fitness", "f_min_feasible"}:
        assert "B 8: not computed, the grid has over 2^16 genomes" in titles[unit_label(metric)].replace("\n", " ")
    assert "not computed" not in titles[unit_label("distance")]


@pytest.mark.parametrize("name", SOURCE_PROTOCOLS)
def test_every_figure_has_words_units_and_size(drawn, name):
    paths = drawn[name]
    assert paths, f"{name} drew no figure"
    units = ("(", "[")
    for path in paths:
        width, height, text = _png_text(path)
        assert width >= 800 and 300 <= height <= MAX_HEIGHT, (path, width, height)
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
    assert unit_label("DT_m") in labels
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

    from motionlearn.report.study_report import make_entry, redraw_figures, write_report

    entries = [make_entry(spec, results) for spec, _, results in computed.values()]
    write_report(entries, tmp_path / "report", {"runs": 2, "seed": 0}, {"cores": 2, "packages": {}})
    first = {e.protocol: set(e.figures) for e in entries}
    again = redraw_figures(tmp_path / "report", tmp_path / "again")
    assert set(again) == set(first)
    for name, info in again.items():
        assert set(info["drawn"]) <= first[name], (name, info["drawn"], first[name])
        for rel in info["drawn"]:
            old, new = _png_text(str(tmp_path / "report" / rel)), _png_text(str(tmp_path / "again" / rel))
            assert old == new, rel  # size, title and every axis's words
    names = {n: sorted(p.rsplit("/", 1)[-1] for p in info["drawn"]) for n, info in again.items()}
    assert names["haea-grid"] == ["haea_grid_overview.png"]
    assert names["haea-robots"] == ["haea_robots_per_target.png", "haea_robots_summary.png"]
    assert names["nn-seeded"] == ["nn-seeded_metrics.png"] and again["step-response"]["drawn"] == []
    assert "histories" in again["step-response"]["skipped"]
    # the command, and its error for a folder that is no report
    cli = [sys.executable, "-m", "motionlearn.cli", "figures"]
    done = subprocess.run(
        [*cli, str(tmp_path / "report"), "--out", str(tmp_path / "cli"), "-p", "haea-grid"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0 and done.stdout.startswith("haea-grid: 1 figure(s): figures/haea-grid/"), done.stderr
    assert (tmp_path / "cli" / "figures" / "haea-grid" / "haea_grid_overview.png").is_file()
    missing = subprocess.run([*cli, str(tmp_path / "nothing")], capture_output=True, text=True, timeout=300)
    assert missing.returncode == 2 and "no results.json there" in missing.stderr
