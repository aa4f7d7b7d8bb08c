"""`motionlearn jumps RUN_ID --out FILE`: one run's training samples against their nearest neighbours' commands,
drawn from what a real uvicorn server and SQLite file hold. The records are written by hand, so the points
the figure draws and their jumps are known."""

from __future__ import annotations

from types import SimpleNamespace
from xml.etree import ElementTree

import numpy as np
import pytest

from motionlearn.core.results import RunResult
from motionlearn.core.spec import ExperimentSpec
from motionlearn.study.experiment import plan
from tests.services.cli.test_cli_analysis import cli

TRAINED = [
    {"x": 1.0, "y": 0.0, "commands": [10.0, 20.0], "outcome": "accepted"},
    {"x": 1.1, "y": 0.0, "commands": [12.0, 18.0], "outcome": "accepted"},
    {"x": 3.0, "y": 3.0, "commands": [90.0, 90.0], "outcome": "queued"},  # not in the final set: never drawn
    {"x": 5.0, "y": 5.0, "commands": [-30.0, 40.0], "outcome": "accepted"},
]
"""Nearest by target: sample 0's is 1 and 1's is 0 (jumps 2 + 2 = 4 deg each); sample 2 at (5, 5) is 6.34 mu
from sample 1 and 6.40 from sample 0, so its neighbour is 1: |-30 - 12| + |40 - 18| = 64 deg. Mean 24."""


def test_jumps_figure_draws_each_sample_against_its_nearest():
    from motionlearn.study.figures import jumps_figure

    fig = jumps_figure(TRAINED, 120.0, "by hand")
    panels = [ax for ax in fig.get_axes() if ax.collections and ax.get_xlabel().startswith("nearest")]
    assert [ax.get_xlabel() for ax in panels] == ["nearest sample's q1 (deg)", "nearest sample's q2 (deg)"]
    q1 = panels[0].collections[0].get_offsets()
    q2 = panels[1].collections[0].get_offsets()
    assert np.array_equal(q1, [[12.0, 10.0], [10.0, 12.0], [12.0, -30.0]])  # (neighbour's, own) per sample
    assert np.array_equal(q2, [[18.0, 20.0], [20.0, 18.0], [18.0, 40.0]])
    assert np.array_equal(panels[0].collections[0].get_array(), [4.0, 4.0, 64.0])  # colour: the summed jump
    hist = next(ax for ax in fig.get_axes() if ax.get_title().startswith("mean"))
    assert hist.get_title() == "mean 24 deg" and sum(p.get_height() for p in hist.patches) == 3
    with pytest.raises(ValueError, match="fewer than two"):
        jumps_figure(TRAINED[:1], 120.0, "one sample")


@pytest.fixture
def api(fresh_api):
    return fresh_api


def test_jumps_draws_any_run_and_refuses_what_it_cannot(api, tmp_path):
    from PIL import Image

    spec = ExperimentSpec.model_validate({"protocol": "nn-dependent", "runs": 2, "seed": 1})
    info, _ = api.store.create_experiment(spec, len(plan(spec)))
    done, waiting = api.store.claim_runs("w", 60, 2, experiment_id=info.id, cell_index=0)
    api.store.complete_run(done, RunResult(metrics={"DT_m": 7.5}, records={"trained": TRAINED}), 1.0)

    png = tmp_path / "jumps.png"
    drawn = cli(api, "jumps", done.run_id, "--out", str(png))
    assert drawn.exit_code == 0, drawn.output
    assert f"the 3 samples of run {done.run_id}'s final training set" in drawn.stderr
    title = Image.open(png).text["Title"]
    assert "nn-dependent run 0, DT_m 7.5 mu, 2 DOF, hidden [6,6]" in title, title
    svg = tmp_path / "jumps.svg"
    assert cli(api, "jumps", done.run_id, "--out", str(svg)).exit_code == 0
    root = ElementTree.parse(svg).getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg" and "DT_m 7.5 mu" in svg.read_text()

    running = cli(api, "jumps", waiting.run_id, "--out", str(tmp_path / "no.png"))
    assert running.exit_code == 1 and f"run {waiting.run_id} is running" in running.stderr, running.output
    assert "Traceback" not in running.output and not (tmp_path / "no.png").exists()
    api.store.complete_run(
        waiting, RunResult(metrics={"DT_m": 1.0}, records={"trained": [TRAINED[0], TRAINED[2]]}), 1.0
    )
    one = cli(api, "jumps", waiting.run_id, "--out", str(tmp_path / "no.png"))  # one accepted sample
    assert one.exit_code == 1 and "fewer than two training samples" in one.stderr and "Traceback" not in one.output
    unknown = cli(api, "jumps", f"{info.id}-c9-r0", "--out", str(tmp_path / "no.png"))
    assert unknown.exit_code == 1 and f"{info.id}-c9-r0" in unknown.stderr and "Traceback" not in unknown.output
    nowhere = SimpleNamespace(url="http://127.0.0.1:9")  # no server there: the refusals come before any request
    for out, words in ((tmp_path / "x.gif", "*.png or *.svg"), (tmp_path, "a folder")):
        refused = cli(nowhere, "jumps", done.run_id, "--out", str(out))
        assert refused.exit_code == 2 and words in refused.stderr, refused.output
