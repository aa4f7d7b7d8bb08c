"""The dashboard's charts and forms on awkward data (issue 27, item 7), end to end: the real ``motionlearn serve``
and a headless Chromium.

What a chart draws is read from the canvas itself: an init script records every ``fillText`` (its text, the
context's transform and the text's measured box) since the canvas was last cleared, so the tests see the
tick labels as drawn and check them against the data: a constant metric's ticks distinct and around its
value, no error bar for a zero spread (the series' pixels off its line), integer ticks for ``robot.joints``,
every column of the strip plot labelled with its whole label and no two texts of a chart overlapping
(rotated boxes, separating-axis test). The experiment page of a 180-row sweep (the README's) has its plots
on the first screen, a one-cell experiment no empty "Across cells", the cell selector the cells'
parameters; run compare heads each run with its experiment, cell and run; the new-experiment form has one
row per swept key and shows the API's 422 at the row it names.
"""

from __future__ import annotations

import json
import re
from types import SimpleNamespace

import httpx
import numpy as np
import pytest

from motionlearn.study.experiment import stat
from services.serve_process import serve_process
from tests.services.api.test_dashboard import (  # noqa: F401  (browser and page are fixtures)
    ARTIFACTS,
    UNLABELED,
    browser,
    needs_chromium,
    no_console_errors,
    page,
    screenshot,
    wait_done,
)

pytestmark = needs_chromium

TEXT_LOG = """(() => {
  const P = CanvasRenderingContext2D.prototype;
  const fillText = P.fillText;
  const clearRect = P.clearRect;
  P.clearRect = function (x, y, w, h) {
    if (x === 0 && y === 0) this.canvas.__texts = [];
    return clearRect.apply(this, arguments);
  };
  P.fillText = function (text, x, y) {
    const m = this.measureText(text);
    const t = this.getTransform();
    (this.canvas.__texts ||= []).push({ text: String(text), x, y, align: this.textAlign, baseline: this.textBaseline,
      left: m.actualBoundingBoxLeft, right: m.actualBoundingBoxRight, ascent: m.actualBoundingBoxAscent,
      descent: m.actualBoundingBoxDescent, t: [t.a, t.b, t.c, t.d, t.e, t.f] });
    return fillText.apply(this, arguments);
  };
})();"""

OFF_LINE = """([sel, rgb]) => {
  // pixels of the colour rgb (within 60) more than 8 px above or below the row that has most of them
  const c = document.querySelector(sel);
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  const rows = new Array(c.height).fill(0);
  for (let i = 0; i < d.length; i += 4) {
    if (Math.abs(d[i] - rgb[0]) + Math.abs(d[i + 1] - rgb[1]) + Math.abs(d[i + 2] - rgb[2]) < 60) rows[(i / 4 / c.width) | 0]++;
  }
  const line = rows.indexOf(Math.max(...rows));
  const dpr = window.devicePixelRatio || 1;
  return { line, total: rows.reduce((a, b) => a + b, 0),
    off: rows.reduce((n, k, y) => n + (Math.abs(y - line) > 8 * dpr ? k : 0), 0) };
}"""
BLUE = [0x1F, 0x77, 0xB4]  # charts.js color(0)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dashboard-charts")
    env = {"MOTIONLEARN_HEARTBEAT_SECONDS": "0.5", "MOTIONLEARN_POLL_SECONDS": "0.1"}
    with serve_process(folder, env=env, start_timeout=90) as server:
        with httpx.Client(base_url=server.url, timeout=30) as http:
            yield SimpleNamespace(url=server.url, http=http, log=server.log)


def submit(served, spec: dict) -> str:
    res = served.http.post("/experiments", json=spec)
    assert res.status_code == 202, res.text
    return res.json()["id"]


@pytest.fixture(scope="module")
def corpus(served):
    """Three robots (joints 2, 3, 4) over 3 targets; the README's sweep (population 6, 12, 24 x joints 2, 3 over
    30 targets: 180 rows); one cell without groups."""
    ids = SimpleNamespace(
        robots=submit(
            served, {"protocol": "haea-robots", "runs": 2, "seed": 1, "name": "robots", "set": {"targets.count": 3}}
        ),
        sweep=submit(
            served,
            {
                "protocol": "haea-robots",
                "runs": 1,
                "seed": 1,
                "name": "readme sweep",
                "set": {"haea.generations": 5},
                "sweep": {"haea.population": [6, 12, 24], "robot.joints": [2, 3]},
            },
        ),
        single=submit(
            served,
            {"protocol": "haea-convergence", "runs": 1, "seed": 2, "name": "one cell", "set": {"haea.generations": 5}},
        ),
    )
    for experiment_id in vars(ids).values():
        assert wait_done(served, experiment_id, timeout=120)["status"] == "succeeded"
    return ids


@pytest.fixture
def texts_page(page):
    page.add_init_script(TEXT_LOG)
    return page


# ------------------------------------------------------------------ what a canvas drew


def drawn(pg, selector: str) -> list[dict]:
    """The texts drawn on the canvas since it was last cleared, each with its box's four corners (canvas px)."""
    items = pg.evaluate("(sel) => document.querySelector(sel).__texts || []", selector)
    for it in items:
        a, b, c, d, e, f = it["t"]
        local = [
            (it["x"] - it["left"], it["y"] - it["ascent"]),
            (it["x"] + it["right"], it["y"] - it["ascent"]),
            (it["x"] + it["right"], it["y"] + it["descent"]),
            (it["x"] - it["left"], it["y"] + it["descent"]),
        ]
        it["quad"] = [(a * x + c * y + e, b * x + d * y + f) for x, y in local]
        it["anchor"] = (a * it["x"] + c * it["y"] + e, b * it["x"] + d * it["y"] + f)
    return [it for it in items if it["text"].strip()]


def _separated(p: list, q: list) -> bool:
    """Whether two convex quads are apart (a separating axis among their edges' normals; touching by < 0.5 px is apart)."""
    for quad in (p, q):
        for i in range(4):
            (x0, y0), (x1, y1) = quad[i], quad[(i + 1) % 4]
            nx, ny = y0 - y1, x1 - x0
            norm = (nx * nx + ny * ny) ** 0.5 or 1
            pp = [(x * nx + y * ny) / norm for x, y in p]
            qq = [(x * nx + y * ny) / norm for x, y in q]
            if max(pp) <= min(qq) + 0.5 or max(qq) <= min(pp) + 0.5:
                return True
    return False


def overlaps(items: list[dict]) -> list[tuple[str, str]]:
    return [
        (a["text"], b["text"])
        for i, a in enumerate(items)
        for b in items[i + 1 :]
        if not _separated(a["quad"], b["quad"])
    ]


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def y_tick_values(items: list[dict]) -> list[float]:
    """The y axis's tick labels (numbers drawn right-aligned at the axis), top to bottom."""
    ticks = [
        it for it in items if it["align"] == "right" and it["baseline"] == "middle" and _number(it["text"]) is not None
    ]
    return [_number(it["text"]) for it in sorted(ticks, key=lambda it: it["anchor"][1])]


def x_tick_texts(items: list[dict]) -> list[str]:
    """A numeric x axis's tick labels (centred under the box), left to right."""
    ticks = [
        it for it in items if it["align"] == "center" and it["baseline"] == "top" and _number(it["text"]) is not None
    ]
    return [it["text"] for it in sorted(ticks, key=lambda it: it["anchor"][0])]


def labels_by_column(items: list[dict]) -> list[str]:
    """The texts drawn at one x (a category label on one line, or wrapped over several), joined top to bottom."""
    columns: dict[int, list[dict]] = {}
    for it in items:
        columns.setdefault(round(it["anchor"][0]), []).append(it)
    return [" ".join(it["text"] for it in sorted(col, key=lambda it: it["anchor"][1])) for col in columns.values()]


# ------------------------------------------------------------------ the charts

CONSTANT = """async ([rows]) => {
  const { acrossCells } = await import(new URL('ui/static/pages/sweep_plot.js', document.baseURI).href);
  const box = document.createElement('div');
  box.id = 'constant-case';
  box.style.width = '1200px';
  document.querySelector('main').append(box);
  acrossCells(box, { groupLabel: 'target' }).update({ metrics: ['share'], rows });
  return box.querySelectorAll('canvas').length;
}"""


def test_a_constant_metric_gets_distinct_ticks_and_no_error_bars(served, texts_page):
    """A metric equal in every run and cell: the server's mean and std of equal values (numpy leaves 1e-17), and
    a grouped cell's per-run means (the page's own mean and std) — ticks around the value, no bar."""
    pg = texts_page
    # numpy's mean and std of three equal runs, as results stored before experiment.stat gave exactly 0 hold them
    # (and the page's own per-run means still may): the page must draw them as a constant too
    equal = np.array([0.1, 0.1, 0.1])
    noisy = {"mean": float(equal.mean()), "std": float(equal.std(ddof=1)), "n": 3, "values": equal.tolist()}
    assert 0 < noisy["std"] < 1e-15 and noisy["mean"] != 0.1, noisy
    assert stat(equal.tolist())["std"] == 0.0  # what the server computes now
    one = [
        {"cell": c, "label": f"p={p}", "params": {"p": p}, "group": None, "runs": 3, "metrics": {"share": noisy}}
        for c, p in enumerate((1, 2, 3))
    ]
    grouped = [
        {
            "cell": c,
            "label": f"p={p}",
            "params": {"p": p},
            "group": {"target": g},
            "runs": 3,
            "metrics": {"share": noisy},
        }
        for c, p in enumerate((1, 2, 3))
        for g in range(2)
    ]
    pg.goto(served.url + "/")
    pg.wait_for_selector("main")
    for rows, canvases in ((one, ["#sweep-plot-0"]), (grouped, ["#sweep-plot-0", "#strip-plot"])):
        pg.evaluate("document.querySelector('#constant-case')?.remove()")
        assert pg.evaluate(CONSTANT, [rows]) == len(canvases)
        for canvas in canvases:
            items = drawn(pg, canvas)
            ticks = y_tick_values(items)
            labels = [it["text"] for it in items if _number(it["text"]) in ticks]
            assert len(ticks) >= 3 and len(set(ticks)) == len(ticks), (canvas, labels)
            assert ticks == sorted(ticks, reverse=True) and ticks[-1] < 0.1 < ticks[0], (canvas, ticks)
            assert (ticks[0] - ticks[-1]) > 1e-3, f"{canvas}: an axis of float noise {ticks}"
            pixels = pg.evaluate(OFF_LINE, [canvas, BLUE])
            assert pixels["total"] > 50 and pixels["off"] == 0, (canvas, pixels)  # the line and dots only, no bars
            assert not overlaps(items), (canvas, overlaps(items))
    cells = pg.eval_on_selector_all("#per-cell-table tbody td.num", "tds => tds.map((td) => td.textContent)")
    assert cells == ["2", "0.1 ± 0"] * 3, cells  # the table too: no "± 1.7e-17"
    screenshot(pg, "dashboard-constant-metric")
    no_console_errors(pg)


def test_integer_parameters_get_integer_ticks(served, corpus, texts_page):
    pg = texts_page
    pg.goto(f"{served.url}/#/experiments/{corpus.robots}")
    pg.wait_for_selector("#sweep-plot-0")
    pg.wait_for_selector("#parallel-plot")
    assert "against robot.joints" in pg.inner_text("figure:has(#sweep-plot-0)")
    for i in range(pg.locator("canvas.sweep-plot").count()):
        items = drawn(pg, f"#sweep-plot-{i}")
        ticks = x_tick_texts(items)
        assert ticks and all(re.fullmatch(r"\d+", t) for t in ticks), ticks
        assert {"2", "3", "4"} <= set(ticks), ticks
        assert not overlaps(items), overlaps(items)
    # parallel coordinates: the labels beside the robot.joints axis
    items = drawn(pg, "#parallel-plot")
    axis_x = next(it["anchor"][0] for it in items if it["text"] == "robot.joints")
    beside = [it["text"] for it in items if it["align"] == "left" and abs(it["anchor"][0] - axis_x) < 12]
    assert beside and set(beside) <= {"2", "3", "4"}, beside
    assert not overlaps(items), overlaps(items)
    no_console_errors(pg)


@pytest.mark.parametrize("width", [1360, 560])
def test_the_strip_plot_labels_every_column_without_overlaps(served, corpus, texts_page, width):
    pg = texts_page
    pg.set_viewport_size({"width": width, "height": 900})
    results = served.http.get(f"/experiments/{corpus.sweep}/results").json()
    cells = list(dict.fromkeys(r["label"] for r in results["rows"]))
    assert len(cells) == 6 and "population=12 joints=3" in cells
    pg.goto(f"{served.url}/#/experiments/{corpus.sweep}")
    pg.wait_for_selector("#strip-plot")
    for metric in results["metrics"][:3]:
        pg.select_option("#strip-metric", metric)
        items = drawn(pg, "#strip-plot")
        shown = labels_by_column(items)
        missing = [c for c in cells if c not in shown]
        assert not missing, (metric, missing, shown)
        assert not any("…" in it["text"] for it in items), shown
        assert not overlaps(items), (metric, overlaps(items))
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    pg.locator("figure:has(#strip-plot)").screenshot(path=str(ARTIFACTS / f"dashboard-strip-{width}.png"))
    no_console_errors(pg)


# ------------------------------------------------------------------ the experiment page


def test_a_long_sweep_table_does_not_push_the_plots_down(served, corpus, page):
    page.goto(f"{served.url}/#/experiments/{corpus.sweep}")
    page.wait_for_selector("#sweep-plot-0")
    page.wait_for_function("document.querySelectorAll('#results-table tbody tr').length === 180")
    top = page.evaluate("document.querySelector('#sweep-plot-0').getBoundingClientRect().top + scrollY")
    assert top < 1200, f"the first plot starts {top:.0f} px down"
    # the table is one click away, whole
    assert page.is_hidden("#results-table")
    page.click("#results-fold summary")
    assert page.is_visible("#results-table")
    assert page.locator("#results-table tbody tr").count() == 180
    assert "180 rows" in page.inner_text("#results-fold summary")
    no_console_errors(page)


def test_one_cell_has_no_empty_across_section(served, corpus, page):
    page.goto(f"{served.url}/#/experiments/{corpus.single}")
    page.wait_for_function("document.querySelectorAll('#results-table tbody tr').length === 1")
    assert page.is_hidden("#across-section") and page.is_hidden("#across-title")
    page.goto(f"{served.url}/#/experiments/{corpus.robots}")
    page.wait_for_selector("#sweep-plot-0")
    assert page.is_visible("#across-section") and page.inner_text("#across-title") == "Across cells"
    no_console_errors(page)


def test_the_cell_selector_reads_the_cells_parameters(served, corpus, page):
    for experiment_id in (corpus.robots, corpus.sweep):
        labels = list(
            dict.fromkeys(r["label"] for r in served.http.get(f"/experiments/{experiment_id}/results").json()["rows"])
        )
        page.goto(f"{served.url}/#/experiments/{experiment_id}")
        page.wait_for_selector("#results-table", state="attached")  # folded for the sweep's 180 rows
        page.wait_for_function("(n) => document.querySelectorAll('#cell-select option').length === n", arg=len(labels))
        options = page.eval_on_selector_all("#cell-select option", "os => os.map((o) => [o.value, o.textContent])")
        assert options == [[str(i), label] for i, label in enumerate(labels)], options
        page.select_option("#cell-select", "1")
        page.wait_for_selector(f"#runs-table caption:has-text('{labels[1]}')")
    assert labels[0] == "population=6 joints=2"
    no_console_errors(page)


def test_run_compare_heads_each_run_by_experiment_cell_and_run(served, corpus, page):
    pick = [f"{corpus.robots}-c0-r0", f"{corpus.robots}-c0-r1", f"{corpus.robots}-c2-r1", f"{corpus.sweep}-c0-r0"]
    page.goto(f"{served.url}/#/runs/compare?ids={','.join(pick)}")
    page.wait_for_selector("#run-compare-metrics")
    heads = page.locator("#run-compare-runs thead th").all_inner_texts()
    assert [h.strip() for h in heads] == [
        "robots · joints=2 · run 0",
        "robots · joints=2 · run 1",
        "robots · joints=4 · run 1",
        "readme sweep · population=6 joints=2 · run 0",
    ], heads
    columns = page.locator("#run-compare-metrics thead th").all_inner_texts()[1:]
    assert len(set(columns)) == len(columns) == 2 * len(pick) - 1, columns
    assert all("run " in c for c in columns) and "Δ robots · joints=4 · run 1" in columns, columns
    # two runs of one cell: the columns say which run, the header still says where from
    page.evaluate(f"location.hash = '#/runs/compare?ids={pick[0]},{pick[1]}'")
    page.wait_for_function("document.querySelectorAll('#run-compare-metrics thead th').length === 4")
    assert page.locator("#run-compare-metrics thead th").all_inner_texts()[1:] == ["run 0", "run 1", "Δ run 1"]
    assert [h.strip() for h in page.locator("#run-compare-runs thead th").all_inner_texts()] == [
        "robots · joints=2 · run 0",
        "robots · joints=2 · run 1",
    ]
    no_console_errors(page)


# ------------------------------------------------------------------ the sweep form


def test_the_sweep_form_has_a_row_per_key_and_flags_a_bad_value_at_it(served, corpus, page):
    page.goto(f"{served.url}/#/new?protocol=haea-robots")
    page.wait_for_selector("#sweep-add")
    page.fill("#runs", "1")
    rows = page.locator("#sweep-editor .sweep-row")
    for key, values in (("haea.population", "6, x"), ("robot.joints", "2, 3"), ("haea.bits", "5")):
        page.click("#sweep-add")
        row = rows.last
        row.locator(".sweep-key").fill(key)
        row.locator(".sweep-values").fill(values)
    rows.nth(2).locator("button", has_text="Remove").click()
    assert rows.count() == 2
    spec = json.loads(page.inner_text("#spec-preview"))
    assert spec["sweep"] == {"haea.population": [6, "x"], "robot.joints": [2, 3]}
    assert (
        "≥ 2" in rows.nth(0).inner_text() and "integer" in rows.nth(0).inner_text()
    )  # the key's range from the schema
    assert not page.evaluate(UNLABELED)

    # the API's 422 names sweep.haea.population: its message at that row's values, the other row clean
    answer = served.http.post("/experiments", json=spec)
    assert answer.status_code == 422
    problem = answer.json()["detail"][0]
    assert problem["field"] == "sweep.haea.population"
    page.click("#submit")
    error = rows.nth(0).locator(".field-error")
    error.wait_for(state="visible")
    assert error.inner_text() in problem["msg"] and "valid integer" in error.inner_text(), (error.inner_text(), problem)
    assert rows.nth(0).locator(".sweep-values").get_attribute("aria-invalid") == "true"
    assert rows.nth(0).locator(".sweep-key").get_attribute("aria-invalid") is None
    assert rows.nth(1).locator(".field-error").is_hidden()
    screenshot(page, "dashboard-sweep-form-422")

    # an unknown key: at the key
    rows.nth(0).locator(".sweep-key").fill("haea.populatio")
    rows.nth(0).locator(".sweep-values").fill("6, 12")
    page.click("#submit")
    page.wait_for_function("document.querySelector('#sweep-editor .sweep-key').getAttribute('aria-invalid') === 'true'")
    assert "did you mean 'haea.population'" in rows.nth(0).locator(".field-error").inner_text()

    # fixed: submitted, the sweep as typed
    rows.nth(0).locator(".sweep-key").fill("haea.population")
    page.click("#submit")
    page.wait_for_url(re.compile(r"#/experiments/[0-9a-f]+$"))
    created = page.url.rsplit("/", 1)[1]
    page.wait_for_selector("#exp-progress-text")  # its page mounted (a mount still awaiting would clear the next page)
    assert served.http.get(f"/experiments/{created}").json()["spec"]["sweep"] == {
        "haea.population": [6, 12],
        "robot.joints": [2, 3],
    }
    served.http.post(f"/experiments/{created}/cancel")

    # an experiment's sweep comes back as rows
    page.goto(f"{served.url}/#/new?from={corpus.sweep}")
    page.wait_for_function("document.querySelectorAll('#sweep-editor .sweep-row').length === 2")
    assert [rows.nth(i).locator(".sweep-key").input_value() for i in range(2)] == ["haea.population", "robot.joints"]
    assert [rows.nth(i).locator(".sweep-values").input_value() for i in range(2)] == ["6, 12, 24", "2, 3"]
    assert json.loads(page.inner_text("#spec-preview"))["sweep"] == {
        "haea.population": [6, 12, 24],
        "robot.joints": [2, 3],
    }
    no_console_errors(page)
