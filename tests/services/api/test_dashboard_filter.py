"""The list page's filter box (the filter language of GET /experiments?filter=, issue 27 item 1) in a headless
Chromium against the real ``motionlearn serve``: parameter terms whose answers are known from the specs
submitted, a sort by a metric with the matching cells shown, a bad term's message at the box, the state in
the hash, and the issue's done-when path: filter, select what is shown, compare, plot a metric against a
parameter across them (GET /across)."""

from __future__ import annotations

import re

from tests.services.api.test_dashboard import UNLABELED, needs_chromium, no_console_errors, screenshot
from tests.services.api.test_dashboard import browser, page  # noqa: F401  (fixtures)
from tests.services.api.test_dashboard_analysis import api_ids, corpus, served, wait_rows  # noqa: F401  (fixtures too)

pytestmark = needs_chromium


def test_filter_box_sort_by_metric_error_and_across(served, corpus, page):
    page.goto(served.url + "/")
    wait_rows(page, api_ids(served))
    # alpha leaves haea.generations at its default (20), beta sets 5, delta 10: known from the specs
    page.fill("#filter", "params.haea.generations = 5")
    wait_rows(page, [corpus.beta])
    page.fill("#filter", "params.haea.generations < 15 and protocol = 'haea-grid'")
    wait_rows(page, [corpus.delta, corpus.beta])  # newest first
    assert "filter=params.haea.generations" in page.url
    page.fill("#filter", "params.haea.generations = 20 and tag = 'baseline'")
    wait_rows(page, [corpus.alpha])

    # a bad term: the server's message at the box, naming the term and what is allowed; nothing listed
    page.fill("#filter", "metrics.distanse < 3")
    page.wait_for_selector("#filter-error:not([hidden])")
    message = page.inner_text("#filter-error")
    assert "metrics.distanse < 3" in message and "did you mean 'distance'?" in message, message
    assert page.get_attribute("#filter", "aria-invalid") == "true"
    assert page.is_hidden("#experiments-table")

    # by a metric: the order the API gives (each experiment by its matching cells' smallest mean), the cells shown
    page.fill("#filter", "protocol = 'haea-grid' and metrics.distance >= 0")
    grid = api_ids(served, filter="protocol = 'haea-grid' and metrics.distance >= 0")
    wait_rows(page, grid)
    assert sorted(grid) == sorted([corpus.alpha, corpus.beta, corpus.delta])
    assert page.is_hidden("#filter-error") and page.get_attribute("#filter", "aria-invalid") is None
    page.select_option("#sort-metric", "distance")
    by_metric = api_ids(
        served, filter="protocol = 'haea-grid' and metrics.distance >= 0", sort="metrics.distance", order="asc"
    )
    wait_rows(page, by_metric)
    assert "sort=metrics.distance" in page.url
    cells = served.http.get(
        "/experiments",
        params={
            "filter": "protocol = 'haea-grid' and metrics.distance >= 0",
            "sort": "metrics.distance",
            "order": "asc",
        },
    ).json()["cells"]
    first = [c for c in cells if c["experiment"] == by_metric[0]]
    shown = page.locator(f"tr[data-id='{by_metric[0]}'] .matched-cells li").all_inner_texts()
    assert len(shown) == len(first) and shown[0].startswith(f"{first[0]['label']} (1 run): distance")
    page.reload()  # the state is in the hash
    wait_rows(page, by_metric)
    assert page.input_value("#filter") == "protocol = 'haea-grid' and metrics.distance >= 0"
    assert page.input_value("#sort-metric") == "distance"
    assert not page.evaluate(UNLABELED)
    screenshot(page, "dashboard-list-filter")

    # the done-when: what the filter found, compared, and a metric against a parameter across them
    page.click("#select-shown")
    page.click("#compare-selected")
    page.wait_for_url(re.compile(r"#/compare\?ids="))
    assert sorted(page.url.split("ids=", 1)[1].split(",")) == sorted(by_metric)
    page.wait_for_selector("#across-values tbody tr")
    page.select_option("#across-metric", "distance")
    page.select_option("#across-x", "param.haea.generations")
    page.wait_for_function("document.querySelectorAll('#across-values tbody tr').length === 3")
    shown_x = page.eval_on_selector_all("#across-values tbody tr", "rows => rows.map(r => r.dataset.x)")
    assert shown_x == ["5", "10", "default"]
    no_console_errors(page)
