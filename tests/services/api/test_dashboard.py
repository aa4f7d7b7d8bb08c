"""The dashboard served by the API: static files, and a real headless Chromium driving it end to end.

The browser tests start the real ``motionlearn serve`` (database upgrade + local Ray with 2 CPUs +
queue worker + uvicorn, one process; real SQLite in tmp_path) on a free loopback port and drive
``/usr/bin/chromium`` (the Debian package; ``MOTIONLEARN_CHROMIUM`` overrides) with Playwright:
submit an experiment through the generated form (a 422 shown at its field first), follow it to
done, read its results and figures, open the arm window and check that the canvas is drawn and
changes over time (pixel data of two frames), an nn run's arm window with its networks, and a
cancel from the list. No console errors are allowed. Screenshots go to ``tests/artifacts/``
(``MOTIONLEARN_TEST_ARTIFACTS`` overrides); their paths are printed.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from pathlib import Path
from types import SimpleNamespace

import httpx
import pytest

from services.settings import Settings
from services.serve_process import serve_process

ROOT = Path(__file__).resolve().parents[3]
STATIC = ROOT / "services" / "api" / "static"
CHROMIUM = os.environ.get("MOTIONLEARN_CHROMIUM", "/usr/bin/chromium")
ARTIFACTS = Path(os.environ.get("MOTIONLEARN_TEST_ARTIFACTS", ROOT / "tests" / "artifacts"))
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
EXPECTED_CONSOLE = re.compile(r"Failed to load resource: the server responded with a status of 422")
"""The form's deliberate invalid submission: the browser logs the API's 422 response itself."""


# ------------------------------------------------------------------ static files (no browser)


@pytest.fixture(scope="module")
def app_server(tmp_path_factory, migrated_db, live_server):
    folder = tmp_path_factory.mktemp("dashboard-static")
    shutil.copy(migrated_db, folder / "motionlearn.sqlite")
    with live_server(Settings(data_dir=folder)) as server:
        yield server


def static_files() -> list[Path]:
    return sorted(p for p in STATIC.rglob("*") if p.is_file())


def test_index_at_root_and_ui(app_server):
    for path in ("/", "/ui"):
        res = app_server.http.get(path)
        assert res.status_code == 200 and res.headers["content-type"].startswith("text/html")
        assert '<script type="module" src="ui/static/app.js">' in res.text
        assert 'lang="en"' in res.text and "<main" in res.text
    res = app_server.http.get("/ui/", follow_redirects=False)
    assert res.status_code == 308 and res.headers["location"] == "../ui"
    assert app_server.http.get("/ui/", follow_redirects=True).url.path == "/ui"


def test_every_asset_is_served_with_its_type_and_revalidates(app_server):
    types = {".js": "text/javascript", ".css": "text/css", ".html": "text/html", ".svg": "image/svg+xml"}
    files = static_files()
    assert {"index.html", "app.js", "api.js", "style.css", "charts.js", "dom.js"} <= {p.name for p in files}
    for path in files:
        rel = path.relative_to(STATIC).as_posix()
        res = app_server.http.get(f"/ui/static/{rel}")
        assert res.status_code == 200, rel
        assert res.headers["content-type"].startswith(types[path.suffix]), (rel, res.headers["content-type"])
        assert res.content == path.read_bytes() and res.headers["cache-control"] == "no-cache"
        again = app_server.http.get(f"/ui/static/{rel}", headers={"If-None-Match": res.headers["etag"]})
        assert again.status_code == 304 and not again.content
    assert app_server.http.get("/favicon.ico").status_code == 200


def test_no_file_outside_the_static_folder(app_server):
    for path in (
        "/ui/static/nope.js",
        "/ui/static/%2e%2e/app.py",
        "/ui/static/..%2f..%2fapp.py",
        "/ui/static/%2e%2e/%2e%2e/routes/dashboard.py",
        "/ui/static/pages",
    ):
        assert app_server.http.get(path).status_code == 404, path


def test_modules_resolve_and_nothing_is_fetched_from_elsewhere():
    """Every relative import names a shipped file; no CDN, no absolute URL (the page works behind a prefix)."""
    pattern = re.compile(r"""(?:import\s*\(\s*|from\s+|import\s+)["'](\.{1,2}/[^"']+)["']""")
    for path in static_files():
        text = path.read_text()
        if path.suffix == ".js":
            for ref in pattern.findall(text):
                assert (path.parent / ref).resolve().is_file(), f"{path.name} imports missing {ref}"
        external = [u for u in re.findall(r"""https?://[^\s"'<>)]+""", text) if "www.w3.org" not in u]
        assert not external, f"{path.name} refers to {external}"
        assert not re.search(r"""(?:src|href)=["']/""", text), f"{path.name} has a root-absolute URL"


# ------------------------------------------------------------------ the browser

try:
    from playwright import sync_api as playwright_api
except ImportError:  # pragma: no cover - the browser tests need `pip install playwright`
    playwright_api = None
_browser_missing = playwright_api is None or not Path(CHROMIUM).exists()
if _browser_missing and os.environ.get("CI"):
    # In CI the setup must have installed them (make test does): a skip would hide a missing install step.
    raise RuntimeError(f"CI needs the playwright package and Chromium at {CHROMIUM}")
needs_chromium = pytest.mark.skipif(
    _browser_missing,
    reason=f"needs the playwright package and Chromium at {CHROMIUM} (apt-get install -y chromium)",
)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """`motionlearn serve` in a subprocess: API + queue worker + local Ray (2 CPUs), SQLite in tmp_path."""
    folder = tmp_path_factory.mktemp("dashboard-serve")
    env = {"MOTIONLEARN_HEARTBEAT_SECONDS": "0.5", "MOTIONLEARN_POLL_SECONDS": "0.1"}
    with serve_process(folder, env=env, start_timeout=90) as server:
        with httpx.Client(base_url=server.url, timeout=30) as http:
            yield SimpleNamespace(url=server.url, http=http, log=server.log)


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 1360, "height": 900})
    pg = context.new_page()
    pg.set_default_timeout(30_000)
    pg.console_errors = []
    pg.on("console", lambda m: pg.console_errors.append(m.text) if m.type == "error" else None)
    pg.on("pageerror", lambda e: pg.console_errors.append(f"uncaught: {e}"))
    pg.on("dialog", lambda d: d.accept())
    yield pg
    context.close()


def no_console_errors(pg) -> None:
    unexpected = [e for e in pg.console_errors if not EXPECTED_CONSOLE.search(e)]
    assert not unexpected, unexpected


def screenshot(pg, name: str) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    pg.screenshot(path=str(path), full_page=True)
    print(f"screenshot: {path}")
    return path


INK = """(sel) => {
  const c = document.querySelector(sel);
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  const r0 = d[0], g0 = d[1], b0 = d[2];
  let ink = 0;
  for (let i = 0; i < d.length; i += 4) if (Math.abs(d[i] - r0) + Math.abs(d[i + 1] - g0) + Math.abs(d[i + 2] - b0) > 30) ink++;
  return {ink, total: d.length / 4};
}"""
SNAP = """(sel) => {
  const c = document.querySelector(sel);
  window.__snap = c.getContext('2d').getImageData(0, 0, c.width, c.height).data.slice();
  return window.__snap.length;
}"""
DIFF = """(sel) => {
  const c = document.querySelector(sel);
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  const s = window.__snap;
  if (!s || s.length !== d.length) return -1;
  let n = 0;
  for (let i = 0; i < d.length; i += 4) if (d[i] !== s[i] || d[i + 1] !== s[i + 1] || d[i + 2] !== s[i + 2]) n++;
  return n;
}"""


UNLABELED = """() => [...document.querySelectorAll('main input, main select, main textarea, main button')]
  .filter((el) => !(el.labels && el.labels.length) && !el.getAttribute('aria-label') && !el.getAttribute('aria-labelledby')
    && !(el.tagName === 'BUTTON' && el.textContent.trim()))
  .map((el) => el.outerHTML.slice(0, 120))"""


def ink(pg, selector: str) -> float:
    out = pg.evaluate(INK, selector)
    return out["ink"] / out["total"]


def changes_over_time(pg, selector: str, wait: float = 0.4) -> int:
    pg.evaluate(SNAP, selector)
    time.sleep(wait)
    return pg.evaluate(DIFF, selector)


def wait_done(served, experiment_id: str, timeout: float = 90) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        info = served.http.get(f"/experiments/{experiment_id}", params={"wait": 5}).json()
        if info["status"] in ("succeeded", "failed", "cancelled"):
            return info
        assert time.monotonic() < deadline, info


def play_sequence(page, count: int, logged: str) -> None:
    """Play the arm window's sequence of ``count`` targets at 4x until the log says ``logged``; the arm moved."""
    page.fill("#sequence-count", str(count))
    page.select_option("#speed", "4")
    page.click("#play-sequence")
    page.wait_for_function(
        "(text) => document.querySelector('#log').innerText.includes(text)", arg=logged, timeout=30_000
    )
    assert changes_over_time(page, "#arm-canvas") > 100


def submit_and_wait(served, spec: dict, before=None) -> str:
    """Submit over HTTP, call ``before(id)`` (e.g. open its page), wait until it succeeded; its id."""
    res = served.http.post("/experiments", json=spec)
    assert res.status_code == 202, res.text
    experiment_id = res.json()["id"]
    if before is not None:
        before(experiment_id)
    info = wait_done(served, experiment_id, timeout=120)
    assert info["status"] == "succeeded", served.http.get(f"/experiments/{experiment_id}/runs").text
    return experiment_id


@needs_chromium
def test_submit_follow_results_and_arm_window(served, page):
    started = time.monotonic()
    page.goto(served.url + "/")
    page.wait_for_selector(".empty:not([hidden])")
    paint = page.evaluate("""() => {
      const p = performance.getEntriesByName('first-contentful-paint')[0];
      return p ? p.startTime : performance.getEntriesByType('navigation')[0].domContentLoadedEventEnd;
    }""")
    assert 0 < paint < 1000, f"first paint after {paint} ms"
    assert page.get_attribute("nav a[data-nav=experiments]", "aria-current") == "page"
    assert "● ok" in page.inner_text("#health")
    screenshot(page, "dashboard-first-visit")

    # the form, generated from the JSON Schema; the API's 422 shown at the fields
    page.click("nav >> text=New experiment")
    page.wait_for_selector("#protocol")
    page.select_option("#protocol", "haea-grid")
    assert page.locator(".field[data-path='haea.population'] select").count() == 1  # a protocol axis
    page.fill("#runs", "0")
    page.click("#submit")
    page.wait_for_selector("#err-runs:not([hidden])")
    assert "greater than or equal to 1" in page.inner_text("#err-runs")
    assert page.get_attribute("#runs", "aria-invalid") == "true"
    joints = page.locator(".field[data-path='robot.joints'] input")
    assert page.get_attribute(f"label[for='{joints.get_attribute('id')}']", "for")  # a <label for>
    joints.fill("9")
    page.fill("#runs", "2")
    page.click("#submit")
    err = page.locator(".field[data-path='robot.joints'] .field-error")
    err.wait_for(state="visible")
    assert "less than or equal to 8" in err.inner_text() and joints.get_attribute("aria-invalid") == "true"
    assert "set.robot.joints" in page.inner_text("#form-errors")
    joints.fill("3")  # back to the protocol's value: no override
    page.fill("#name", "ui test")
    # a spec loaded from a file fills the form (an axis value, a nullable list); saving gives it back
    loaded = {
        "protocol": "haea-grid",
        "runs": 3,
        "seed": 4,
        "name": "loaded",
        "set": {"haea.population": 10, "robot.link_lengths": [100, 70, 70], "haea.f_min": None},
    }
    page.set_input_files(
        "#spec-file",
        files=[{"name": "spec.json", "mimeType": "application/json", "buffer": json.dumps(loaded).encode()}],
    )
    page.wait_for_function("document.querySelector('#spec-preview').innerText.includes('loaded')")
    assert json.loads(page.inner_text("#spec-preview")) == loaded
    assert page.locator(".field[data-path='haea.population'] select option:checked").inner_text() == "10"
    assert page.input_value(".field[data-path='robot.link_lengths'] input") == "100, 70, 70"
    with page.expect_download() as saved:
        page.click("text=Save spec…")
    assert json.loads(Path(saved.value.path()).read_text()) == loaded
    unlabeled = page.evaluate(UNLABELED)
    assert not unlabeled, unlabeled
    page.click("text=Reset to defaults")
    page.fill("#runs", "2")
    page.fill("#seed", "0")
    page.fill("#name", "ui test")
    assert json.loads(page.inner_text("#spec-preview")) == {
        "protocol": "haea-grid",
        "runs": 2,
        "seed": 0,
        "set": {},
        "name": "ui test",
    }
    assert "6 cells × 2 runs = 12 runs" in page.inner_text("#runs-help")
    page.click("#submit")

    # the experiment page follows it to done (long-poll), then shows results and figures
    page.wait_for_url(re.compile(r"#/experiments/[0-9a-f]+$"))
    experiment_id = page.url.rsplit("/", 1)[1]
    page.wait_for_selector(".status-line .badge-succeeded", timeout=90_000)
    assert "12/12 runs done" in page.inner_text("#exp-progress-text")
    page.wait_for_function("document.querySelectorAll('#results-table tbody tr').length === 12")
    first_row = page.inner_text("#results-table tbody tr")
    assert "population=5 bits=8" in first_row and " ± " in first_row
    # every metric column says what it is, from the glossary (GET /protocols/{name}): tooltip, unit, legend
    from motionlearn.core.glossary import lookup

    page.wait_for_selector("#metric-legend dt")
    headers = page.eval_on_selector_all(
        "#results-table th[data-metric]", "els => els.map(e => [e.dataset.metric, e.textContent, e.title])"
    )
    legend = page.inner_text("#metric-legend")
    assert headers
    for name, text, title in headers:
        entry = lookup(name)
        assert entry.description in title and entry.label in title, (name, title)
        assert text == (f"{name} ({entry.unit})" if entry.unit in ("mu", "deg", "s", "%") else name), text
        assert name in legend and entry.description in legend
    assert "distance (mu)" in [t for _, t, _ in headers] and "not micro" in legend
    page.wait_for_selector("#fig-best-per-target")
    assert ink(page, "#fig-best-per-target") > 0.02
    assert page.locator("#runs-table tbody tr").count() == 2
    assert page.locator("#dl-results-csv").is_visible() and page.locator("#cancel").is_hidden()
    with page.expect_download() as download:
        page.click("#dl-results-csv")
    assert download.value.suggested_filename == f"{experiment_id}-results.csv"
    with page.expect_download() as download:  # the runs in long form, as GET /experiments/{id}/export.csv
        page.click("#dl-runs-csv")
    assert download.value.suggested_filename == f"{experiment_id}-runs.csv"
    assert (
        Path(download.value.path()).read_bytes() == served.http.get(f"/experiments/{experiment_id}/export.csv").content
    )
    with page.expect_download() as download:  # a chart as a PNG
        page.click("button.png-download[data-for='fig-best-per-target']")
    assert download.value.suggested_filename == "fig-best-per-target.png"
    assert Path(download.value.path()).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    screenshot(page, "dashboard-experiment")

    # the list shows it done, without a reload
    page.click("nav >> text=Experiments")
    page.wait_for_selector(f"tr[data-id='{experiment_id}'][data-status='succeeded']")
    assert "12/12 runs" in page.inner_text(f"tr[data-id='{experiment_id}']")

    # the arm window of a HAEA run: the protocol's targets, reached with the run's own answers (records.best)
    page.go_back()
    page.click("#runs-table tbody tr >> text=Arm window")
    page.wait_for_selector("#arm-canvas")
    page.wait_for_function(
        """document.querySelector('#log').innerText.includes("commands from the run's HAEA answer")"""
    )
    assert page.get_attribute("#play", "aria-pressed") == "true"
    assert changes_over_time(page, "#arm-canvas") > 100, "the arm does not move"
    assert changes_over_time(page, "#motors-canvas") > 20, "the motors' graph does not follow"
    assert ink(page, "#arm-canvas") > 0.02
    page.select_option("#speed", "4")
    page.wait_for_function("document.querySelector('#log').innerText.includes('■ t = 4.00 s')", timeout=20_000)
    assert page.get_attribute("#play", "aria-pressed") == "false"
    assert changes_over_time(page, "#arm-canvas", 0.2) == 0  # paused at the end: nothing moves
    # step back, then a click in the workspace: a new target, a new movement
    page.click("#step-back")
    assert page.input_value("#time-slider") != "1000"
    box = page.locator("#arm-canvas").bounding_box()
    page.mouse.click(box["x"] + box["width"] * 0.7, box["y"] + box["height"] * 0.35)
    page.wait_for_function("document.querySelectorAll('#log .log-head').length >= 2")
    assert "commands from a fresh HAEA search" in page.inner_text("#log")  # not one of the run's targets
    assert page.get_attribute("#play", "aria-pressed") == "true"
    assert changes_over_time(page, "#arm-canvas") > 100
    # typed commands out of range: the API's 422 at the field, the run's joint range (150 > its 120) or, past
    # any joint's +-180, the schema's bound (issue 28 item 3: the document states it)
    page.fill("#cmd-1", "150")
    page.click("#run-commands")
    page.wait_for_selector("#commands-error:not([hidden])")
    assert "outside the joint range" in page.inner_text("#commands-error")
    page.fill("#cmd-1", "500")
    page.click("#run-commands")
    page.wait_for_function("document.querySelector('#commands-error').innerText.includes('180')")
    assert "commands.1" in page.inner_text("#commands-error")
    assert page.get_attribute("#cmd-1", "aria-invalid") == "true"
    page.fill("#cmd-1", "45")
    page.click("#run-commands")
    page.wait_for_function("document.querySelector('#log').innerText.includes('commands from given commands')")
    assert not page.evaluate(UNLABELED)
    time.sleep(1.2)
    screenshot(page, "dashboard-arm-window-haea")
    no_console_errors(page)
    print(f"browser flow: {time.monotonic() - started:.1f} s")


@needs_chromium
def test_nn_run_arm_window_uses_the_networks(served, page):
    from motionlearn.study.protocols.registry import PROTOCOLS

    if "nn-seeded" not in PROTOCOLS:
        pytest.skip("nn protocols are not registered")
    spec = {
        "protocol": "nn-seeded",
        "runs": 1,
        "seed": 1,
        "name": "tiny nn-seeded",
        "set": {"robot.joints": 2, "training.size": 3, "network.max_iterations": 50, "training.test_targets": 5},
    }
    experiment_id = submit_and_wait(served, spec, before=lambda eid: page.goto(f"{served.url}/#/experiments/{eid}"))
    page.wait_for_selector(".status-line .badge-succeeded", timeout=30_000)
    for figure in ("#fig-threshold", "#fig-distance", "#fig-ts-size"):
        page.wait_for_selector(figure)
        assert ink(page, figure) > 0.01, figure
    page.wait_for_selector("#runs-table >> text=Weights")
    screenshot(page, "dashboard-experiment-nn")

    page.click("#runs-table >> text=Arm window")
    page.wait_for_selector("#arm-canvas")
    assert page.input_value("#solver") == "networks"
    page.wait_for_function("document.querySelector('#log').innerText.includes('commands from the networks')")
    assert changes_over_time(page, "#arm-canvas") > 100
    run = served.http.get(f"/experiments/{experiment_id}/runs").json()["items"][0]
    detail = served.http.get(f"/runs/{run['id']}").json()
    first = detail["records"]["tested"][0]
    # the window's movement is the endpoint's, which is the run's test of the networks
    shown = page.inner_text("#readout")
    assert f"{first['d_T']:.3f} mu" in shown, (shown, first)
    page.check("#show-trained")
    play_sequence(page, 2, "test targets 2/2")
    screenshot(page, "dashboard-arm-window-nn")
    no_console_errors(page)


POSE_RUNS = {"robot.joints": 2, "training.size": 3, "training.test_targets": 3, "network.max_iterations": 100}


@needs_chromium
@pytest.mark.parametrize(
    "spec, cell, records, distance, kind",
    [
        (
            {
                "protocol": "level2-sequence",
                "runs": 1,
                "seed": 2,
                "name": "tiny path",
                "set": {"sequence.waypoints": 3},
            },
            0,
            "path",
            "distance",
            "the run's path",
        ),
        # level 1b from a pose: nn-pose's cell with pose inputs, each test movement from its own start pose
        (
            {"protocol": "nn-pose", "runs": 1, "seed": 2, "name": "tiny poses", "set": POSE_RUNS},
            2,
            "tested",
            "d_T",
            "test movements from their poses",
        ),
    ],
    ids=["level2-path", "nn-pose-tests"],
)
def test_a_run_from_poses_plays_its_movements_from_pose_to_pose(served, page, spec, cell, records, distance, kind):
    experiment_id = submit_and_wait(served, spec)
    runs = served.http.get(f"/experiments/{experiment_id}/runs").json()["items"]
    run = next(r for r in runs if r["cell_index"] == cell)
    rows = served.http.get(f"/runs/{run['id']}").json()["records"][records]
    page.goto(f"{served.url}/#/runs/{run['id']}/arm")
    page.wait_for_selector("#arm-canvas")
    page.wait_for_function("(kind) => document.querySelector('#log').innerText.includes(kind)", arg=kind)
    play_sequence(page, 3, f"{kind} 3/3")
    # the last movement shown is the run's own: from its start pose, ending at its recorded distance
    page.wait_for_function(
        f"document.querySelector('#readout').innerText.includes('{rows[2][distance]:.3f} mu')", timeout=30_000
    )
    screenshot(page, f"dashboard-arm-window-{records}")
    no_console_errors(page)


@needs_chromium
def test_cancel_from_the_list(served, page):
    res = served.http.post(
        "/experiments",
        json={
            "protocol": "haea-convergence",
            "runs": 200,
            "seed": 2,
            "set": {"haea.generations": 3000},
            "name": "to cancel",
        },
    )
    assert res.status_code == 202, res.text
    experiment_id = res.json()["id"]
    page.goto(served.url + "/")
    row = f"tr[data-id='{experiment_id}']"
    page.wait_for_selector(f"{row}[data-status='running']", timeout=30_000)  # progress, live
    page.select_option("#status-filter", "running")
    page.wait_for_selector(row)
    page.click(f"{row} button[aria-label='Cancel experiment {experiment_id}']")  # its confirm() is accepted
    page.wait_for_selector(f"{row}[data-status='cancelled'], #list-summary:has-text('No running')", timeout=15_000)
    page.select_option("#status-filter", "cancelled")
    page.wait_for_selector(f"{row}[data-status='cancelled']")
    assert served.http.get(f"/experiments/{experiment_id}").json()["status"] == "cancelled"
    no_console_errors(page)


def test_the_api_docs_render_in_chromium_offline(served, page):
    """/docs drawn by Chromium from this server's files alone: every request the page makes goes to the server,
    and Swagger UI (5: it reads the OpenAPI 3.1 document; 4 shows "unable to render") shows the API's title and
    its operations."""
    elsewhere = []
    page.on("request", lambda r: None if r.url.startswith(served.url) else elsewhere.append(r.url))
    page.goto(f"{served.url}/docs")
    page.wait_for_selector(".swagger-ui .info .title", timeout=30_000)
    assert "motionlearn" in page.inner_text(".swagger-ui .info .title")
    page.wait_for_selector(".opblock-summary-path", timeout=30_000)
    paths = page.eval_on_selector_all(".opblock-summary-path", "els => els.map(e => e.textContent)")
    assert any("/experiments" in p for p in paths) and any("/compare" in p for p in paths)
    assert not elsewhere, elsewhere
