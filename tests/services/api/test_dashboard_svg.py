"""The dashboard's SVG downloads (issue 27, item 5), end to end: the real ``motionlearn serve`` and a headless
Chromium. Every chart's PNG button has an SVG one beside it; the file it saves is parsed with Python's XML
parser and held against the canvas itself: its <text> elements are the texts the canvas drew (recorded from the
canvas's own fillText calls, in order, at the same places), the data are paths of the series' colour (no raster
<image>), and the SVG rendered back by the browser matches the canvas pixel for pixel but for anti-aliasing.
"""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace
from xml.etree import ElementTree

import httpx
import pytest

from services.serve_process import serve_process
from tests.services.api.test_dashboard import (  # noqa: F401  (browser and page are fixtures)
    browser,
    needs_chromium,
    no_console_errors,
    page,
    wait_done,
)
from tests.services.api.test_dashboard_charts import TEXT_LOG, drawn

pytestmark = needs_chromium
SVG = "{http://www.w3.org/2000/svg}"
BLUE = "#1f77b4"  # charts.js color(0)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dashboard-svg")
    env = {"MOTIONLEARN_HEARTBEAT_SECONDS": "0.5", "MOTIONLEARN_POLL_SECONDS": "0.1"}
    with serve_process(folder, env=env, start_timeout=90) as server:
        with httpx.Client(base_url=server.url, timeout=30) as http:
            yield SimpleNamespace(url=server.url, http=http)


@pytest.fixture(scope="module")
def corpus(served):
    """Two haea-grid experiments (20 and 5 generations) to compare; a haea-robots one for the experiment page."""

    def submit(spec: dict) -> str:
        res = served.http.post("/experiments", json=spec)
        assert res.status_code == 202, res.text
        return res.json()["id"]

    grid = {"protocol": "haea-grid", "runs": 1, "seed": 1}
    ids = SimpleNamespace(
        alpha=submit({**grid, "name": "grid alpha", "set": {"targets.count": 2}}),
        beta=submit({**grid, "name": "grid beta", "set": {"targets.count": 2, "haea.generations": 5}}),
        robots=submit({"protocol": "haea-robots", "runs": 2, "seed": 1, "name": "robots", "set": {"targets.count": 3}}),
    )
    for experiment_id in vars(ids).values():
        assert wait_done(served, experiment_id, timeout=120)["status"] == "succeeded"
    return ids


BESIDE = """() => [...document.querySelectorAll('button.png-download')].map((png) => {
  const next = png.nextElementSibling;
  return { for: png.dataset.for, next: next && next.matches('button.svg-download') ? next.dataset.for : null,
    text: next?.textContent ?? null, drawn: Boolean(document.getElementById(png.dataset.for)?.__texts) };
})"""

# the downloaded SVG drawn back onto a canvas of the chart's backing-store size, against the chart's own pixels
RASTER = """async ([sel, svg]) => {
  const c = document.querySelector(sel);
  const img = new Image();
  img.src = URL.createObjectURL(new Blob([svg], { type: 'image/svg+xml' }));
  await img.decode();
  const o = document.createElement('canvas');
  o.width = c.width;
  o.height = c.height;
  const g = o.getContext('2d');
  g.drawImage(img, 0, 0, c.width, c.height);
  const a = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  const b = g.getImageData(0, 0, c.width, c.height).data;
  let differ = 0;
  let ink = 0;
  const bg = [a[0], a[1], a[2]];
  for (let i = 0; i < a.length; i += 4) {
    if (Math.abs(a[i] - bg[0]) + Math.abs(a[i + 1] - bg[1]) + Math.abs(a[i + 2] - bg[2]) > 96) ink++;
    if (Math.abs(a[i] - b[i]) + Math.abs(a[i + 1] - b[i + 1]) + Math.abs(a[i + 2] - b[i + 2]) > 96) differ++;
  }
  return { differ, ink, pixels: a.length / 4 };
}"""


def _matrix(element) -> tuple[float, ...]:
    found = re.fullmatch(r"matrix\(([^)]*)\)", element.get("transform", "matrix(1 0 0 1 0 0)"))
    assert found, element.get("transform")
    return tuple(float(v) for v in found.group(1).split())


def check_svg(pg, canvas_id: str) -> dict:
    """Download the chart's SVG and hold it against what the canvas drew; returns the measures."""
    with pg.expect_download() as download:
        pg.click(f"button.svg-download[data-for='{canvas_id}']")
    assert download.value.suggested_filename.endswith(".svg")
    source = Path(download.value.path()).read_text(encoding="utf-8")
    root = ElementTree.fromstring(source.encode("utf-8"))
    assert root.tag == f"{SVG}svg"
    assert not list(root.iter(f"{SVG}image")), "a raster image in the SVG"
    css_width = pg.evaluate("(id) => document.getElementById(id).clientWidth", canvas_id)
    css_height = pg.evaluate("(id) => document.getElementById(id).clientHeight", canvas_id)
    assert float(root.get("width")) == pytest.approx(css_width, abs=1)
    assert float(root.get("height")) == pytest.approx(css_height, abs=1)
    view = [float(v) for v in root.get("viewBox").split()]
    to_css = float(root.get("width")) / view[2]

    # the texts: those the canvas drew, in order, anchored at the same x (and y within a line: SVG viewers
    # place the canvas's baselines as an alphabetic one, moved by the measured distance)
    canvas_texts = drawn(pg, f"#{canvas_id}")
    svg_texts = [t for t in root.iter(f"{SVG}text") if (t.text or "").strip()]
    assert [t.text for t in svg_texts] == [it["text"] for it in canvas_texts], canvas_id
    assert len(svg_texts) >= 4, [t.text for t in svg_texts]  # ticks on both axes at least
    anchors = {"left": "start", "start": "start", "center": "middle", "right": "end", "end": "end"}
    for element, it in zip(svg_texts, canvas_texts):
        a, b, c, d, e, f = _matrix(element)
        x, y = float(element.get("x")), float(element.get("y"))
        cx, cy = it["anchor"]
        size = float(element.get("font-size").removesuffix("px"))
        assert element.get("text-anchor") == anchors[it["align"]], (it["text"], element.attrib)
        if b == 0 and c == 0:
            assert (a * x + e) * to_css == pytest.approx(cx * to_css, abs=0.01), it["text"]
        assert abs((b * x + d * y + f) - cy) * to_css <= size and abs((a * x + c * y + e) - cx) * to_css <= size
    # the data: paths (or rects) in the first series' colour
    shapes = [s for tag in ("path", "rect") for s in root.iter(f"{SVG}{tag}")]
    assert any(BLUE in (s.get("stroke"), s.get("fill")) for s in shapes), canvas_id
    assert all(s.get("d", "M").startswith("M") for s in shapes)
    raster = pg.evaluate(RASTER, [f"#{canvas_id}", source])
    assert raster["ink"] > 0.01 * raster["pixels"], raster
    assert raster["differ"] <= 0.02 * raster["ink"], (canvas_id, raster)
    return raster


def check_page(pg, least: int) -> list[str]:
    buttons = pg.evaluate(BESIDE)
    assert buttons and all(b["next"] == b["for"] and b["text"] == "SVG" for b in buttons), buttons
    checked = [b["for"] for b in buttons if b["drawn"]]
    assert len(checked) >= least, buttons
    for canvas_id in checked:
        check_svg(pg, canvas_id)
    return checked


def test_the_experiment_page_saves_every_chart_as_svg(served, corpus, page):
    page.add_init_script(TEXT_LOG)
    page.goto(f"{served.url}/#/experiments/{corpus.robots}")
    page.wait_for_selector("#fig-best-per-target")
    page.wait_for_function("document.getElementById('fig-best-per-target').__texts?.length > 0")
    checked = check_page(page, 1)
    assert "fig-best-per-target" in checked
    no_console_errors(page)


def test_the_compare_page_saves_its_charts_as_svg(served, corpus, page):
    page.add_init_script(TEXT_LOG)
    page.goto(f"{served.url}/#/compare?ids={corpus.alpha},{corpus.beta}")
    page.wait_for_selector("canvas.compare-plot")
    page.wait_for_function("document.querySelector('canvas.compare-plot').__texts?.length > 0")
    page.wait_for_function("document.querySelector('#across-plot')?.__texts?.length > 0")
    checked = check_page(page, 2)
    assert any(c.startswith("compare-plot-") for c in checked), checked
    no_console_errors(page)
