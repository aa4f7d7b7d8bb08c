"""Free text and strict types at the API's door, and stored text on the way to a terminal.

Against a real uvicorn server and SQLite file (tests/conftest.py: live_server): names with control characters
are a 422 naming the field, with nothing stored; booleans are not integers (``runs: true``); ids of the
wrong form are a 404 that does not echo them; and the CLI's ``list``/``status`` never print a control
character, even for a name stored before the rule (put in the database directly).
"""

from __future__ import annotations

import re
import unicodedata

import pytest
import typer
from typer.testing import CliRunner

from motionlearn.spec import ExperimentSpec
from motionlearn.text import CONTROL_RE, control_error, printable
from services.cli import register
from test_api import PROTOCOL, spec

HOSTILE = {
    "CSI colour": "build \x1b[31mFAILED\x1b[0m",
    "OSC title": "x\x1b]0;owned\x07",
    "NUL": "a\x00b",
    "BEL": "ring\x07",
    "DEL": "a\x7fb",
    "C1 CSI": "a\x9b31mb",
    "C1 NEL": "a\x85b",
    "RTL override": "invoice\u202egnp.exe",
    "isolate": "a\u2066b\u2069",
    "line separator": "a\u2028b",
    "newline": "two\nlines",
    "tab": "a\tb",
}
FINE = ["demo: 2-DOF arm", "température", "腕の学習", "robot 🤖", "a [bold]b[/bold]", "x" * 200]

APP = typer.Typer()
register(APP)


@pytest.fixture
def api(fresh_api):
    return fresh_api


def total(api) -> int:
    return api.http.get("/experiments").json()["total"]


def test_the_refused_characters_are_exactly_c0_c1_del_and_bidi_controls():
    """An independent reference: Unicode's categories. Every Cc character and every bidi embedding, override
    and isolate is refused, plus the line/paragraph separators; no letter, mark, symbol or space is."""
    bidi = {0x202A, 0x202B, 0x202C, 0x202D, 0x202E, 0x2066, 0x2067, 0x2068, 0x2069}
    for code in range(0x3000):
        char = chr(code)
        expected = unicodedata.category(char) == "Cc" or code in bidi or code in (0x2028, 0x2029)
        assert (control_error(char) is not None) == expected, hex(code)
        shown = printable(char)
        assert CONTROL_RE.search(shown) is None, hex(code)
        assert (shown == char) == (not expected), hex(code)


@pytest.mark.parametrize("label", sorted(HOSTILE))
def test_a_name_with_control_characters_is_a_422_naming_the_field(api, label):
    before = total(api)
    response = api.http.post("/experiments", json=spec(name=HOSTILE[label]))
    assert response.status_code == 422, response.text
    (problem,) = response.json()["detail"]
    assert problem["field"] == "name" and "control character U+" in problem["msg"]
    assert total(api) == before   # nothing stored


def test_ordinary_names_are_kept_as_given(api):
    for name in FINE:
        created = api.http.post("/experiments", json=spec(name=name))
        assert created.status_code == 202, created.text
        assert api.http.get(f"/experiments/{created.json()['id']}").json()["name"] == name


@pytest.mark.parametrize("body, field", [
    ({"runs": True}, "runs"), ({"runs": 2.5}, "runs"), ({"runs": "2"}, "runs"), ({"seed": False}, "seed"),
    ({"seed": "7"}, "seed"), ({"set": {"robot.joints": True}}, "set.robot.joints"),
    ({"set": {"haea.generations": "10"}}, "set.haea.generations"), ({"set": {"sim.t": True}}, "set.sim.t"),
    ({"set": {"network.hidden": [4, True]}}, "set.network.hidden"),
    ({"sweep": {"haea.bits": [4, False]}}, "sweep.haea.bits"), ({"name": 5}, "name"),
])
def test_booleans_and_strings_are_not_numbers(api, body, field):
    before = total(api)
    response = api.http.post("/experiments", json=spec(**body))
    assert response.status_code == 422, response.text
    fields = [p["field"] for p in response.json()["detail"]]
    assert any(f == field or f.startswith(field + ".") for f in fields), (fields, field)
    assert total(api) == before


def test_integers_still_count_as_numbers(api):
    """Strict is not stricter than JSON: an integer where a number is due is that number."""
    response = api.http.post("/experiments", json=spec(set={"sim.t": 4, "controller.gain": 1}))
    assert response.status_code == 202, response.text
    body = api.http.get(response.json()["url"]).json()
    assert body["spec"]["set"] == {"sim.t": 4, "controller.gain": 1}


def test_trajectory_bodies_are_strict_too(api):
    run_id = "0" * 12 + "-c0-r0"   # well formed, unknown: the body is checked first
    for body, field in (({"random": 1}, "random"), ({"frames": "10"}, "frames"), ({"seed": True}, "seed"),
                        ({"commands": [True, 1.0]}, "commands.0"), ({"target": ["1", 2]}, "target.0")):
        response = api.http.post(f"/runs/{run_id}/trajectory", json=body)
        assert response.status_code == 422, (body, response.text)
        assert field in [p["field"] for p in response.json()["detail"]], (body, response.text)


@pytest.mark.parametrize("path", [
    "/experiments/{x}", "/experiments/{x}/results", "/experiments/{x}/runs", "/runs/{x}", "/runs/{x}/weights",
    "/runs/{x}/trajectory",
])
def test_ids_of_the_wrong_form_are_a_404_that_does_not_echo_them(api, path):
    for bad in ("a" * 5000, "0123456789ab%1B%5B31m", "ABCDEF012345", "..%2F..%2Fetc", "0123456789ab-c0"):
        response = api.http.get(path.format(x=bad))
        assert response.status_code == 404, (bad[:20], response.text[:200])
        text = response.text
        assert "aaaaaaaa" not in text and "\x1b" not in text and "[31m" not in text and "etc" not in text
        assert "ABCDEF" not in text
        assert len(text) < 200
    well_formed = "0123456789ab" if path.startswith("/experiments") else "0123456789ab-c0-r0"
    response = api.http.get(path.format(x=well_formed))
    assert response.status_code == 404 and well_formed in response.json()["detail"]


def test_an_artifact_name_of_the_wrong_form_is_not_echoed(api):
    response = api.http.get("/runs/0123456789ab-c0-r0/artifacts/" + "w" * 300)
    assert response.status_code == 404 and "w" * 50 not in response.text


def cli(api, *args):
    return CliRunner().invoke(APP, [*args, "--server", api.url], env={"COLUMNS": "200"})


def test_the_cli_prints_no_control_character_even_for_a_name_stored_before_the_rule(api):
    """A row written directly (as an older version, or a hand-edited database, could have): the API shows it
    escaped, and list / status print it escaped, without Rich markup interpreted."""
    hostile = "pwn \x1b]0;owned\x07\x1b[31mred\u202e [link=http://x]click[/link]"
    legacy = ExperimentSpec.model_construct(**{**ExperimentSpec(protocol=PROTOCOL, runs=1).model_dump(),
                                               "name": hostile})
    info, _ = api.store.create_experiment(legacy, 6)
    body = api.http.get(f"/experiments/{info.id}").json()
    assert CONTROL_RE.search(body["name"]) is None and body["name"] == printable(hostile)
    assert body["spec"]["name"] == body["name"]
    stored = api.store.get_experiment(info.id).spec.name
    assert stored == hostile   # nothing stored is changed
    for args in (["list"], ["status", info.id]):
        result = cli(api, *args)
        assert result.exit_code == 0, result.output
        assert CONTROL_RE.search(result.output.replace("\n", "")) is None, repr(result.output)
        assert "\\x1b" in result.output and "[link=http://x]click[/link]" in result.output


def test_cli_errors_are_neutralised_too(api):
    result = CliRunner().invoke(APP, ["status", "0123456789ab", "--server", api.url])
    assert result.exit_code == 1 and "experiment 0123456789ab not found" in result.output
    from services.cli import _fail

    with pytest.raises(typer.Exit):
        _fail("bad \x1b[2J thing")
    runner = CliRunner()
    probe = typer.Typer()
    probe.command()(lambda: _fail("bad \x1b[2J\u202e thing"))
    result = runner.invoke(probe, [])
    assert result.exit_code == 1 and re.search(r"\\x1b\[2J\\u202e", result.output), repr(result.output)
