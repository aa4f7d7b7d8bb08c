"""The dashboard's analysis views, end to end: the real ``motionlearn serve`` and a headless Chromium.

One server for the module (real SQLite, local Ray with 2 CPUs), started with a low limit
(``MOTIONLEARN_MAX_RUNS_PER_EXPERIMENT=40``) so that the form's estimate can go over it. Small real
experiments (haea-grid with 2 targets, haea-robots with 3, one run or two per cell: a few seconds) are
submitted through the API; the browser then drives the list (search, protocol and tag filters, a
column sort, the state in the hash, the selection to compare), the compare view (both experiments,
the spec differences, the aligned rows against GET /compare, a plot whose pixels change with the
data), the experiment page (tags, notes and name saved and read back through the API, a bad tag's 422
at its field, the sweep plot, the per-target summary against numbers computed here from the results,
the runs table sorted, parallel coordinates of the cells), the run compare (runs ticked on the experiment page,
their metrics against GET /runs/{id}, history charts, a 404 run), the form's estimate (Submit disabled over the limit) and a cancelled
experiment's progress. No console errors (beyond the 422s the browser logs itself). Screenshots go to
``tests/artifacts/``.
"""

from __future__ import annotations

import json
import re
import statistics
import time
from types import SimpleNamespace

import httpx
import pytest

from services.serve_process import serve_process
from tests.services.api.test_dashboard import (  # noqa: F401  (browser and page are fixtures)
    DIFF,
    SNAP,
    UNLABELED,
    browser,
    ink,
    needs_chromium,
    no_console_errors,
    page,
    screenshot,
    wait_done,
)

pytestmark = needs_chromium
RUNS_LIMIT = 40


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dashboard-analysis")
    env = {
        "MOTIONLEARN_HEARTBEAT_SECONDS": "0.5",
        "MOTIONLEARN_POLL_SECONDS": "0.1",
        "MOTIONLEARN_MAX_RUNS_PER_EXPERIMENT": str(RUNS_LIMIT),
    }
    with serve_process(folder, env=env, start_timeout=90) as server:
        with httpx.Client(base_url=server.url, timeout=30) as http:
            yield SimpleNamespace(url=server.url, http=http, log=server.log)


def submit(served, spec: dict, **patch) -> str:
    res = served.http.post("/experiments", json=spec)
    assert res.status_code == 202, res.text
    experiment_id = res.json()["id"]
    if patch:
        assert served.http.patch(f"/experiments/{experiment_id}", json=patch).status_code == 200
    return experiment_id


@pytest.fixture(scope="module")
def corpus(served):
    """Four small finished experiments: three haea-grid (20, 5 and 10 generations; one seed, so the same
    targets: their rows line up), one haea-robots."""
    grid = {"protocol": "haea-grid", "runs": 1, "seed": 1}
    ids = SimpleNamespace(
        alpha=submit(served, {**grid, "name": "grid alpha", "set": {"targets.count": 2}}, tags=["baseline", "week-51"]),
        beta=submit(
            served, {**grid, "name": "grid beta", "set": {"targets.count": 2, "haea.generations": 5}}, tags=["week-51"]
        ),
        delta=submit(served, {**grid, "name": "grid delta", "set": {"targets.count": 2, "haea.generations": 10}}),
        robots=submit(
            served,
            {"protocol": "haea-robots", "runs": 2, "seed": 1, "name": "robots gamma", "set": {"targets.count": 3}},
            notes="three robots",
        ),
    )
    for experiment_id in vars(ids).values():
        assert wait_done(served, experiment_id, timeout=120)["status"] == "succeeded"
    return ids


def row_ids(pg) -> list[str]:
    return pg.eval_on_selector_all("#experiments-table tbody tr", "rows => rows.map(r => r.dataset.id)")


def wait_rows(pg, expected: list[str]) -> None:
    pg.wait_for_function(
        """(want) => {
      const got = [...document.querySelectorAll('#experiments-table tbody tr')].map(r => r.dataset.id);
      return JSON.stringify(got) === JSON.stringify(want);
    }""",
        arg=expected,
        timeout=10_000,
    )


def api_ids(served, **params) -> list[str]:
    return [e["id"] for e in served.http.get("/experiments", params=params).json()["items"]]


def test_list_search_filters_sort_and_selection(served, corpus, page):
    page.goto(served.url + "/")
    everything = api_ids(served)
    wait_rows(page, everything)
    assert set(vars(corpus).values()) <= set(everything)

    page.fill("#search", "BETA")  # case-insensitive, over names, notes and ids (debounced)
    wait_rows(page, [corpus.beta])
    assert "q=BETA" in page.url
    page.fill("#search", "three robots")  # the notes
    wait_rows(page, [corpus.robots])
    page.fill("#search", "")
    wait_rows(page, everything)

    page.select_option("#protocol-filter", "haea-robots")
    wait_rows(page, [corpus.robots])
    page.select_option("#protocol-filter", "haea-grid")
    wait_rows(page, api_ids(served, protocol="haea-grid"))
    assert corpus.robots not in row_ids(page)
    page.fill("#tag-filter", "week-51")
    wait_rows(page, [corpus.beta, corpus.alpha])  # newest first
    page.fill("#tag-filter", "week")  # a tag matches whole
    page.wait_for_selector("#list-summary:has-text('No experiments match')")
    page.click("#clear-filters")
    wait_rows(page, everything)

    # tags as chips; a chip filters by its tag
    chips = page.locator(f"tr[data-id='{corpus.alpha}'] .tag")
    assert chips.all_inner_texts() == ["baseline", "week-51"]
    chips.first.click()
    wait_rows(page, [corpus.alpha])
    assert page.input_value("#tag-filter") == "baseline"
    page.click("#clear-filters")
    wait_rows(page, everything)

    # a column sort: the order the API gives for it, aria-sort, and the other way on a second click
    page.click("th[data-sort='name'] button")
    by_name = api_ids(served, sort="name", order="asc")
    wait_rows(page, by_name)
    assert by_name != everything
    assert page.get_attribute("th[data-sort='name']", "aria-sort") == "ascending"
    assert page.get_attribute("th[data-sort='created']", "aria-sort") is None
    names = page.eval_on_selector_all("#experiments-table tbody tr strong", "els => els.map(e => e.textContent)")
    assert names == sorted(names, key=str.lower)
    page.click("th[data-sort='name'] button")
    wait_rows(page, api_ids(served, sort="name", order="desc"))
    assert page.get_attribute("th[data-sort='name']", "aria-sort") == "descending"

    # the state is in the hash: a reload shows the same view
    page.fill("#search", "grid")
    wait_rows(page, api_ids(served, q="grid", sort="name", order="desc"))
    assert re.search(r"#/\?.*q=grid.*sort=name.*order=desc", page.url), page.url
    page.reload()
    wait_rows(page, api_ids(served, q="grid", sort="name", order="desc"))
    assert page.input_value("#search") == "grid"
    assert page.get_attribute("th[data-sort='name']", "aria-sort") == "descending"

    # select two to compare
    assert page.is_disabled("#compare-selected")
    page.check(f"tr[data-id='{corpus.alpha}'] input.select-row")
    assert page.is_disabled("#compare-selected")
    page.check(f"tr[data-id='{corpus.beta}'] input.select-row")
    assert page.is_enabled("#compare-selected")
    assert not page.evaluate(UNLABELED)
    screenshot(page, "dashboard-list-search")
    page.click("#compare-selected")
    page.wait_for_url(re.compile(r"#/compare\?ids="))
    ids = page.url.split("ids=", 1)[1].split(",")
    assert sorted(ids) == sorted([corpus.alpha, corpus.beta])
    page.wait_for_selector("#compare-experiments")
    no_console_errors(page)


def _mean(text: str) -> float:
    return float(text.split(" ± ")[0].replace("−", "-"))


def test_compare_view(served, corpus, page):
    page.goto(f"{served.url}/#/compare?ids={corpus.alpha},{corpus.beta}")
    page.wait_for_selector("#compare-experiments")
    head = page.inner_text("#compare-experiments")
    for experiment_id, name in ((corpus.alpha, "grid alpha"), (corpus.beta, "grid beta")):
        assert experiment_id in head and name in head
    assert "baseline" in head and "haea-grid" in head

    data = served.http.get("/compare", params={"ids": f"{corpus.alpha},{corpus.beta}"}).json()
    fields = page.eval_on_selector_all("#compare-differences tbody tr", "rows => rows.map(r => r.dataset.field)")
    assert fields == data["differences"] == ["name", "set.haea.generations"]
    assert page.locator("#compare-differences tr[data-field='name'] td").all_inner_texts() == [
        '"grid alpha"',
        '"grid beta"',
    ]
    generations_row = page.locator("#compare-differences tr[data-field='set.haea.generations'] td").all_inner_texts()
    assert generations_row == ["(not set)", "5"]

    # the aligned rows of the selected metric, as GET /compare has them
    metric = page.input_value("#compare-metric")
    expected = [r for r in data["rows"] if r["metric"] == metric]
    assert metric and expected
    cells = page.eval_on_selector_all(
        "#compare-rows tbody tr", "rows => rows.map(r => [...r.cells].map(c => c.textContent))"
    )
    assert len(cells) == len(expected)
    for shown, row in zip(cells, expected):
        assert shown[0] == row["label"] and shown[2] == metric
        for text, value in zip(shown[3:5], row["values"]):
            assert _mean(text) == pytest.approx(value["mean"], rel=1e-3, abs=1e-9), (shown, row)
        delta = row["difference"][1]
        first = shown[5].split(" ")[0]
        assert float(first.replace("+", "").replace("−", "-")) == pytest.approx(delta, rel=1e-3, abs=1e-9)
        test = row["tests"][1]
        if test and test["ci95"]:  # the interval, p and the test's name, as GET /compare has them
            word = "Wilcoxon" if test["paired"] else "Welch"
            p = float(shown[5].split("p=")[1].split()[0])
            assert "[" in shown[5] and p == pytest.approx(test["p"], rel=0.05)
            assert shown[5].split("]")[1].split()[1] == word
    if any(t and t["ci95"] for r in expected for t in r["tests"]):
        notes = page.inner_text("#compare-tests")
        assert ("Welch t interval and p" in notes) or ("Wilcoxon signed-rank" in notes)

    # a metric against a parameter: the parameter the specs differ in, chosen first; the table is GET /across's
    page.wait_for_selector("#across-values tbody tr")
    assert page.input_value("#across-x") == "param.haea.generations"
    across = served.http.get(
        "/across",
        params={
            "ids": f"{corpus.alpha},{corpus.beta}",
            "x": "param.haea.generations",
            "metric": page.input_value("#across-metric"),
        },
    ).json()
    shown_x = page.eval_on_selector_all("#across-values tbody tr", "rows => rows.map(r => r.dataset.x)")
    assert shown_x == [v["x"] for v in across["values"]] == ["5", "default"]
    assert ink(page, "#across-plot") > 0.01
    page.select_option("#across-x", "param.haea.population")
    page.wait_for_function("document.querySelectorAll('#across-values tbody tr').length === 3")
    assert page.eval_on_selector_all("#across-values tbody tr", "rows => rows.map(r => r.dataset.x)") == [
        "5",
        "10",
        "15",
    ]

    with page.expect_download() as download:  # both experiments' runs in long form, as GET /export.csv
        page.click("#dl-compare-csv")
    assert download.value.suggested_filename == "experiments-runs.csv"
    body = open(download.value.path(), "rb").read().decode()
    assert body == served.http.get("/export.csv", params={"ids": f"{corpus.alpha},{corpus.beta}"}).text
    assert corpus.alpha in body and corpus.beta in body

    # one plot per metric, drawn; another pair draws other pixels
    plots = page.locator("canvas.compare-plot")
    assert plots.count() == len({r["metric"] for r in data["rows"]})
    assert ink(page, "#compare-plot-0") > 0.01
    screenshot(page, "dashboard-compare")
    page.evaluate(SNAP, "#compare-plot-0")
    page.evaluate(f"location.hash = '#/compare?ids={corpus.alpha},{corpus.delta}'")
    page.wait_for_function(f"document.querySelector('#compare-experiments')?.innerText.includes('{corpus.delta}')")
    assert ink(page, "#compare-plot-0") > 0.01
    assert page.evaluate(DIFF, "#compare-plot-0") > 50, "the plot did not change with the data"
    assert page.locator("#compare-note").count() == 0

    # another protocol: nothing lines up, and the page says so
    page.evaluate(f"location.hash = '#/compare?ids={corpus.alpha},{corpus.robots}'")
    page.wait_for_selector("#compare-note")
    assert "No result lines up" in page.inner_text("#compare-note")
    assert not page.evaluate(UNLABELED)
    no_console_errors(page)


def test_tags_notes_and_name_are_saved(served, corpus, page):
    url = f"/experiments/{corpus.robots}"
    page.goto(f"{served.url}/#{url}")
    page.wait_for_selector("#exp-progress-text")
    page.click("#annotate summary")
    assert page.input_value("#edit-notes") == "three robots"
    page.fill("#edit-name", "robots renamed")
    page.fill("#edit-tags", "dof, reviewed  dof")
    page.fill("#edit-notes", "three robots\nsecond line: joints 2-4")
    page.click("#save-annotations")
    page.wait_for_selector("#annotate-status:has-text('Saved.')")
    stored = served.http.get(url).json()
    assert (stored["name"], stored["tags"], stored["notes"]) == (
        "robots renamed",
        ["dof", "reviewed"],
        "three robots\nsecond line: joints 2-4",
    )
    assert page.inner_text("h1") == "robots renamed"
    assert page.locator("#exp-tags .tag").all_inner_texts() == ["dof", "reviewed"]
    assert "second line" in page.inner_text("#exp-notes")

    # a tag the API refuses: its 422 at the tags field, nothing changed
    page.fill("#edit-tags", "dof bad!tag")
    page.click("#save-annotations")
    page.wait_for_selector("#err-edit-tags:not([hidden])")
    message = page.inner_text("#err-edit-tags")
    assert "bad!tag" in message and "pattern" in message, message
    assert page.get_attribute("#edit-tags", "aria-invalid") == "true"
    assert page.is_hidden("#err-edit-name")
    assert served.http.get(url).json()["tags"] == ["dof", "reviewed"]
    # a control character in the name: at the name field
    page.fill("#edit-tags", "dof reviewed")
    page.evaluate("document.querySelector('#edit-name').value = 'bell\\u0007'")
    page.dispatch_event("#edit-name", "input")
    page.click("#save-annotations")
    page.wait_for_selector("#err-edit-name:not([hidden])")
    assert "control character" in page.inner_text("#err-edit-name")
    assert served.http.get(url).json()["name"] == "robots renamed"
    assert not page.evaluate(UNLABELED)
    screenshot(page, "dashboard-annotate-422")

    # a reload reads them back
    page.reload()
    page.wait_for_selector("#exp-tags .tag")
    page.click("#annotate summary")
    assert page.input_value("#edit-tags") == "dof reviewed"
    assert page.input_value("#edit-notes") == "three robots\nsecond line: joints 2-4"
    assert page.is_disabled("#save-annotations")  # nothing changed yet
    served.http.patch(url, json={"name": "robots gamma", "tags": [], "notes": "three robots"})
    no_console_errors(page)


def test_sweep_plot_and_per_target_summary(served, corpus, page):
    # haea-grid: population x bits; x = population (3 values), one line per bits value
    page.goto(f"{served.url}/#/experiments/{corpus.alpha}")
    page.wait_for_selector("#sweep-plot-0")
    page.wait_for_function("document.querySelectorAll('#results-table tbody tr').length === 12")
    assert page.locator("canvas.sweep-plot").count() == len(
        served.http.get(f"/experiments/{corpus.alpha}/results").json()["metrics"]
    )
    figure = page.locator("figure:has(#sweep-plot-0)")
    assert figure.locator(".legend li").all_inner_texts() == ["bits=8", "bits=5"]
    assert "against haea.population" in figure.inner_text()
    assert ink(page, "#sweep-plot-0") > 0.01

    # haea-robots: per robot, the mean over the targets (per run, then over the runs), and the strip plot
    page.goto(f"{served.url}/#/experiments/{corpus.robots}")
    page.wait_for_selector("#per-cell-table")
    results = served.http.get(f"/experiments/{corpus.robots}/results").json()
    metric = results["metrics"][1]  # distance
    column = results["metrics"].index(metric) + 2
    shown = page.eval_on_selector_all(
        "#per-cell-table tbody tr", "rows => rows.map(r => [...r.cells].map(c => c.textContent))"
    )
    assert [r[0] for r in shown] == ["joints=2", "joints=3", "joints=4"]
    for cell, row in enumerate(shown):
        targets = [r["metrics"][metric]["values"] for r in results["rows"] if r["cell"] == cell]
        assert row[1] == str(len(targets)) == "3"
        per_run = [statistics.mean(run) for run in zip(*targets)]
        mean, sd = statistics.mean(per_run), statistics.stdev(per_run)
        assert _mean(row[column]) == pytest.approx(mean, rel=1e-3)
        assert float(row[column].split(" ± ")[1]) == pytest.approx(sd, rel=1e-3)
    assert ink(page, "#strip-plot") > 0.01
    assert ink(page, "#sweep-plot-0") > 0.01  # against robot.joints
    assert "against robot.joints" in page.inner_text("figure:has(#sweep-plot-0)")
    page.evaluate(SNAP, "#strip-plot")
    page.select_option("#strip-metric", metric)
    assert page.evaluate(DIFF, "#strip-plot") > 50, "another metric, the same strip plot"
    assert not page.evaluate(UNLABELED)
    screenshot(page, "dashboard-experiment-robots")

    # the runs table sorts by a column
    page.wait_for_function("document.querySelectorAll('#runs-table tbody tr').length === 2")
    run_header = page.locator("#runs-table thead th").first
    run_header.locator("button").click()
    assert run_header.get_attribute("aria-sort") == "ascending"
    assert page.locator("#runs-table tbody th").all_inner_texts() == ["0", "1"]
    run_header.locator("button").click()
    assert run_header.get_attribute("aria-sort") == "descending"
    assert page.locator("#runs-table tbody th").all_inner_texts() == ["1", "0"]
    no_console_errors(page)


def test_estimate_and_submit_over_the_limit(served, page):
    page.goto(f"{served.url}/#/new")
    page.wait_for_selector("#protocol")
    page.select_option("#protocol", "haea-grid")  # 6 cells x 30 runs: over the limit of 40
    page.wait_for_selector("#estimate-problems:not([hidden])")
    problems = page.inner_text("#estimate-problems")
    assert "MOTIONLEARN_MAX_RUNS_PER_EXPERIMENT" in problems and "180 runs" in problems, problems
    assert page.is_disabled("#submit")
    assert page.get_attribute("#estimate-summary", "data-runs") == "180"
    assert not page.evaluate(UNLABELED)
    screenshot(page, "dashboard-estimate-over-limit")

    page.fill("#runs", "2")
    page.wait_for_selector("#estimate-summary[data-runs='12']")
    spec = json.loads(page.inner_text("#spec-preview"))
    expected = served.http.post("/experiments/estimate", json=spec).json()
    assert expected["within_limits"] and expected["runs"] == 12
    summary = page.inner_text("#estimate-summary")
    assert "6 cells · 12 runs" in summary and "worst-case CPU time" in summary, summary
    assert page.is_hidden("#estimate-problems") and page.is_enabled("#submit")

    page.fill("#runs", "0")  # not valid: no estimate; Submit shows the 422 at the field
    page.wait_for_selector("#estimate-summary:has-text('not valid')")
    assert page.is_enabled("#submit")
    page.fill("#runs", "7")  # 42 runs
    page.wait_for_selector("#estimate-summary[data-runs='42']")
    assert page.is_disabled("#submit")
    before = served.http.get("/experiments").json()["total"]
    page.press("#seed", "Enter")  # no implicit submission past a disabled Submit
    time.sleep(0.5)
    assert "#/new" in page.url and served.http.get("/experiments").json()["total"] == before
    no_console_errors(page)


def test_cancelled_progress_says_what_finished(served, page):
    experiment_id = submit(
        served,
        {"protocol": "haea-convergence", "runs": 30, "seed": 5, "name": "cancel me", "set": {"haea.generations": 3000}},
    )
    deadline = time.monotonic() + 90
    while served.http.get(f"/experiments/{experiment_id}").json()["progress"]["runs_succeeded"] < 1:
        assert time.monotonic() < deadline
        time.sleep(0.3)
    served.http.post(f"/experiments/{experiment_id}/cancel")
    info = served.http.get(f"/experiments/{experiment_id}").json()
    p = info["progress"]
    assert info["status"] == "cancelled" and p["runs_cancelled"] > 0 and p["runs_done"] == p["runs_total"]
    page.goto(f"{served.url}/#/?q={experiment_id}")
    row = f"tr[data-id='{experiment_id}']"
    page.wait_for_selector(row)
    text = page.inner_text(f"{row} .progress-text")
    assert text.startswith(f"{p['runs_succeeded']} succeeded") and f"{p['runs_cancelled']} cancelled" in text, text
    value = int(page.get_attribute(f"{row} progress", "value"))
    assert value == round(100 * (p["runs_succeeded"] + p["runs_failed"]) / p["runs_total"]) < 100
    page.click(f"{row} a[href^='#/experiments/']")
    page.wait_for_selector("#results-table caption")
    caption = page.inner_text("#results-table caption")
    assert "cancelled" in caption and "all runs finished" not in caption, caption
    assert int(page.get_attribute("#exp-progress", "value")) == value
    no_console_errors(page)


def test_the_form_shows_what_the_protocol_reads_and_the_plant_in_words(served, page):
    page.goto(f"{served.url}/#/new")
    page.wait_for_selector("#protocol")
    page.select_option("#protocol", "haea-grid")
    page.wait_for_selector("details.group[data-path='robot']")
    ignores = served.http.get("/protocols/haea-grid").json()["ignores"]
    whole = [g for g in ignores if "." not in g]
    assert whole, ignores
    shown = page.eval_on_selector_all("details.group", "els => els.map((e) => e.dataset.path)")
    assert not set(whole) & set(shown) and {"robot", "haea"} <= set(shown), shown
    assert all(g in page.inner_text("#unread-groups") for g in whole)
    for key in (k for k in ignores if "." in k):  # a single key the protocol never reads: no field
        assert page.locator(f".field[data-path='{key}']").count() == 0, key
    assert page.inner_text(".plant-text") == "H(s) = 4/(s² + 12s + 4)"
    page.fill(".field[data-path='robot.plant.num'] input", "5")
    page.wait_for_selector(".plant-text:has-text('H(s) = 5/(s² + 12s + 4)')")

    page.select_option("#protocol", "nn-seeded")  # a protocol that reads the seeded loop shows it
    page.wait_for_selector("details.group[data-path='seeded']")
    assert page.locator("details.group[data-path='network']").count() == 1
    # the network group is a union of learners (its schema a oneOf): the learner's choice, then every learner's
    # fields, each learner's own named so
    learners = page.eval_on_selector_all(
        ".field[data-path='network.learner'] option", "els => els.map((e) => e.value).filter(Boolean)"
    )
    assert {json.loads(v) for v in learners} == {"gaussian-mlp", "rbf"}, learners  # values as JSON, like every enum
    for key, owner in (("network.hidden", "gaussian-mlp"), ("network.rbf_width", "rbf")):
        assert f"{owner} only" in page.inner_text(f".field[data-path='{key}']"), key
    assert page.locator(".field[data-path='network.structure']").count() == 1
    assert page.locator(".field[data-path='targets.count']").count() == 0  # nn-seeded ignores targets.count
    page.select_option("#protocol", "haea-controller")  # section 7's groups show where they are read
    page.wait_for_selector("details.group[data-path='controller_genes']")
    assert page.locator("details.group[data-path='sequence']").count() == 0
    assert not page.evaluate(UNLABELED)
    no_console_errors(page)


def _number(text: str) -> float:
    return float(text.replace("+", "").replace("−", "-"))


def _varied(rows: list[dict]) -> list[str]:
    """The parameters whose value differs between cells, in first-seen order (sweep_plot.js variedParams)."""
    cells = {r["cell"]: r["params"] for r in rows}
    keys = list(dict.fromkeys(k for p in cells.values() for k in p))
    return [k for k in keys if len({json.dumps(p.get(k)) for p in cells.values()}) > 1]


def test_run_compare(served, corpus, page):
    runs = served.http.get(f"/experiments/{corpus.robots}/runs").json()["items"]
    by_cell = {}
    for r in runs:
        by_cell.setdefault(r["cell_index"], []).append(r["id"])
    first_pair, other_pair = by_cell[0][:2], [by_cell[1][0], by_cell[2][1]]

    # tick two runs of cell 0 on the experiment page; one alone does not compare
    page.goto(f"{served.url}/#/experiments/{corpus.robots}")
    page.wait_for_function("document.querySelectorAll('#runs-table input.select-run').length === 2")
    assert page.is_disabled("#compare-runs")
    page.check(f"#runs-table tr[data-run='{first_pair[0]}'] input.select-run")
    assert page.is_disabled("#compare-runs")
    page.check(f"#runs-table tr[data-run='{first_pair[1]}'] input.select-run")
    assert page.is_enabled("#compare-runs")
    # the selection outlives a change of cell (runs of several cells can be compared)
    page.select_option("#cell-select", "1")
    page.wait_for_selector(f"#runs-table tr[data-run='{by_cell[1][0]}']")
    assert page.is_enabled("#compare-runs") and "2 selected" in page.inner_text("#run-selection-text")
    assert not page.evaluate(UNLABELED)
    page.click("#compare-runs")
    page.wait_for_url(re.compile(r"#/runs/compare\?ids="))
    assert page.url.split("ids=", 1)[1].split(",") == first_pair
    page.wait_for_selector("#run-compare-metrics")

    def check_shown(pair):
        head = page.inner_text("#run-compare-runs")
        details = [served.http.get(f"/runs/{run_id}").json() for run_id in pair]
        for d in details:
            assert d["id"] in head and d["experiment_id"] in head
        links = page.eval_on_selector_all(
            "#run-compare-runs a[href^='#/runs/']", "els => els.map(e => e.getAttribute('href'))"
        )
        assert links == [f"#/runs/{run_id}/arm" for run_id in pair]
        metrics = list(dict.fromkeys(k for d in details for k in d["metrics"]))
        rows = page.eval_on_selector_all(
            "#run-compare-metrics tbody tr",
            """rows => rows.map(r => ({metric: r.dataset.metric,
          values: [...r.querySelectorAll('td.value')].map(c => c.textContent),
          deltas: [...r.querySelectorAll('td.delta')].map(c => c.textContent)}))""",
        )
        assert [r["metric"] for r in rows] == metrics and metrics
        for row in rows:
            want = [d["metrics"].get(row["metric"]) for d in details]
            for text, value in zip(row["values"], want, strict=True):
                if value is None:
                    assert text == "—"
                else:
                    assert _number(text) == pytest.approx(value, rel=1e-3, abs=1e-9), (row, want)
            if None not in want:
                assert _number(row["deltas"][0]) == pytest.approx(want[1] - want[0], rel=1e-3, abs=1e-6), (row, want)
        names = list(dict.fromkeys(k for d in details for k in d["histories"]))
        shown = page.eval_on_selector_all("canvas.run-compare-plot", "els => els.map(e => e.dataset.history)")
        assert shown == names and names
        legend = page.locator("#run-compare-figures figure").first.locator(".legend li").all_inner_texts()
        assert legend == pair
        return details

    details = check_shown(first_pair)
    ylabel_axis = page.get_attribute("#run-compare-plot-0", "aria-label")
    assert ("generation" in ylabel_axis) == any(k.startswith("best") for k in details[0]["histories"]), ylabel_axis
    assert ink(page, "#run-compare-plot-0") > 0.01
    screenshot(page, "dashboard-run-compare")
    page.evaluate(SNAP, "#run-compare-plot-0")
    page.evaluate(f"location.hash = '#/runs/compare?ids={','.join(other_pair)}'")
    page.wait_for_function(f"document.querySelector('#run-compare-runs')?.innerText.includes('{other_pair[1]}')")
    check_shown(other_pair)
    assert ink(page, "#run-compare-plot-0") > 0.01
    assert page.evaluate(DIFF, "#run-compare-plot-0") > 50, "another pair of runs, the same chart"
    assert not page.evaluate(UNLABELED)
    no_console_errors(page)

    # a run that does not exist: said so, no chart
    missing = f"{corpus.robots[:-1]}{'0' if corpus.robots[-1] != '0' else '1'}-c0-r0"
    assert served.http.get(f"/runs/{missing}").status_code == 404
    page.evaluate(f"location.hash = '#/runs/compare?ids={first_pair[0]},{missing}'")
    page.wait_for_selector("#run-compare-error")
    message = page.inner_text("#run-compare-error")
    assert f"No run with the id {missing}" in message, message
    assert page.locator("canvas.run-compare-plot").count() == 0
    # the browser logs the 404 response itself; nothing else
    assert all("status of 404" in e for e in page.console_errors), page.console_errors


def test_parallel_coordinates(served, corpus, page):
    results = served.http.get(f"/experiments/{corpus.alpha}/results").json()
    axes = _varied(results["rows"]) + results["metrics"]
    assert len({r["cell"] for r in results["rows"]}) == 6 and _varied(results["rows"]) == [
        "haea.population",
        "haea.bits",
    ]
    page.goto(f"{served.url}/#/experiments/{corpus.alpha}")
    page.wait_for_selector("#parallel-plot")
    assert json.loads(page.get_attribute("#parallel-plot", "data-axes")) == axes
    labels = sorted({r["label"] for r in results["rows"]})
    assert sorted(page.locator("#parallel-legend li").all_inner_texts()) == labels
    assert ink(page, "#parallel-plot") > 0.01
    screenshot(page, "dashboard-parallel")
    page.evaluate(SNAP, "#parallel-plot")

    # another experiment of the same grid (5 generations): other means, other lines
    page.evaluate(f"location.hash = '#/experiments/{corpus.beta}'")
    page.wait_for_function("document.querySelector('h1')?.textContent === 'grid beta'")
    page.wait_for_selector("#parallel-plot")
    assert ink(page, "#parallel-plot") > 0.01
    assert page.evaluate(DIFF, "#parallel-plot") > 50, "other results, the same parallel coordinates"

    # grouped (per target): one line per robot, its axes the varied parameter and the metrics
    robots = served.http.get(f"/experiments/{corpus.robots}/results").json()
    page.goto(f"{served.url}/#/experiments/{corpus.robots}")
    page.wait_for_selector("#parallel-plot")
    assert json.loads(page.get_attribute("#parallel-plot", "data-axes")) == _varied(robots["rows"]) + robots["metrics"]
    assert page.locator("#parallel-legend li").all_inner_texts() == ["joints=2", "joints=3", "joints=4"]
    assert not page.evaluate(UNLABELED)
    no_console_errors(page)

    # a parameter that is not a number: a categorical axis (its values in cell order); a constant one: no axis
    axes = page.evaluate("""async () => {
      const { parallelAxes } = await import(new URL('ui/static/pages/parallel.js', document.baseURI).href);
      const cell = (i, robot, p, d) => ({ cell: i, label: `c${i}`, params: { robot, p, fixed: 3 },
        rows: [{ metrics: { d: { mean: d, std: 0, n: 1 } } }] });
      return parallelAxes([cell(0, 'arm', 5, 1.5), cell(1, 'leg', 10, null), cell(2, 'arm', 15, 4.5)], ['d']);
    }""")
    assert [(a["name"], a["kind"]) for a in axes] == [("robot", "category"), ("p", "number"), ("d", "number")]
    assert axes[0]["categories"] == ["arm", "leg"] and axes[0]["values"] == [0, 1, 0]
    assert (axes[1]["lo"], axes[1]["hi"]) == (5, 15) and axes[2]["values"] == [1.5, None, 4.5]

    # one cell: no parallel coordinates (nothing to draw a line between)
    single = submit(
        served,
        {"protocol": "haea-convergence", "runs": 1, "seed": 2, "name": "one cell", "set": {"haea.generations": 5}},
    )
    assert wait_done(served, single, timeout=120)["status"] == "succeeded"
    page.goto(f"{served.url}/#/experiments/{single}")
    page.wait_for_function("document.querySelectorAll('#results-table tbody tr').length === 1")
    assert page.locator("#parallel-plot").count() == 0 and page.is_hidden("#parallel")
    no_console_errors(page)
