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

from motionlearn.core.spec import ExperimentSpec
from motionlearn.core.text import (
    CONTROL_RE,
    LINES_CONTROL_RE,
    NO_CONTROL_LINES_PATTERN,
    NO_CONTROL_PATTERN,
    control_error,
    printable,
)
from services.cli.main import register
from tests.services.api.test_api import PROTOCOL, spec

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
    "right-to-left mark": "abc\u200f",
    "left-to-right mark": "\u200eabc",
    "arabic letter mark": "a\u061cb",
    "zero width space": "ad\u200bmin",
    "byte order mark": "\ufeffname",
    "word joiner": "a\u2060b",
    "soft hyphen": "ad\u00admin",
    "tag characters": "flag\U000e0041\U000e007f",
    "interlinear annotation": "a\ufff9b",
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


REFUSED_CATEGORIES = {"Cc", "Cf", "Cs", "Zl", "Zp"}  # control, format, surrogate, line and paragraph separators


def test_the_refused_characters_are_exactly_unicodes_control_and_format_characters():
    """An independent reference: Unicode's categories, over every code point. Each Cc, Cf, Cs, Zl and Zp character
    is refused (the bidi controls and marks, zero-width characters, tag characters among them), by the check and
    by the OpenAPI pattern alike, and printed escaped; no letter, mark, symbol or space is."""
    name_pattern, lines_pattern = re.compile(NO_CONTROL_PATTERN), re.compile(NO_CONTROL_LINES_PATTERN)
    for code in range(0x110000):
        char = chr(code)
        expected = unicodedata.category(char) in REFUSED_CATEGORIES
        assert (control_error(char) is not None) == expected, hex(code)
        stated = expected and not 0xD800 <= code <= 0xDFFF  # no Unicode string holds a surrogate: not stated
        assert (name_pattern.fullmatch(char) is None) == stated, hex(code)
        assert (lines_pattern.fullmatch(char) is None) == (stated and char not in "\t\n"), hex(code)
        if expected:
            shown = printable(char)
            assert CONTROL_RE.search(shown) is None and shown.startswith("\\"), hex(code)
            assert LINES_CONTROL_RE.search(printable(char, lines=True)) is None, hex(code)
    for char in ("\u200f", "\u200b", "\ufeff", "\u061c", "\U000e0041", "\x1b", "\x85", "\u202e"):
        assert control_error(char) is not None, repr(char)  # the cases, by name
    assert printable("a\tb\nc\x1b", lines=True) == "a\tb\nc\\x1b" and printable("a\tb") == "a\\x09b"


def test_the_schema_patterns_compile_in_a_code_point_regex_engine_and_state_the_rule():
    """jsonschema-rs (Rust's regex engine, which schemathesis validates and generates with; it refuses patterns
    naming surrogates, and a pattern it cannot compile is dropped): both patterns compile, refuse every hostile
    text (newline and tab: only the name's) and accept letters, CJK, emoji."""
    jsonschema_rs = pytest.importorskip("jsonschema_rs")
    name = jsonschema_rs.validator_for({"type": "string", "pattern": NO_CONTROL_PATTERN})
    lines = jsonschema_rs.validator_for({"type": "string", "pattern": NO_CONTROL_LINES_PATTERN})
    for label, value in HOSTILE.items():
        assert not name.is_valid(value), label
        assert lines.is_valid(value) == (label in ("newline", "tab")), label
    for value in ("Émile 中文 😀 [link] \\ back", "a-b_c.d"):
        assert name.is_valid(value) and lines.is_valid(value + "\n\tmore")


@pytest.mark.parametrize("label", sorted(HOSTILE))
def test_a_name_with_control_characters_is_a_422_naming_the_field(api, label):
    before = total(api)
    response = api.http.post("/experiments", json=spec(name=HOSTILE[label]))
    assert response.status_code == 422, response.text
    (problem,) = response.json()["detail"]
    assert problem["field"] == "name" and "control character U+" in problem["msg"]
    assert total(api) == before  # nothing stored


def test_ordinary_names_are_kept_as_given(api):
    for name in FINE:
        created = api.http.post("/experiments", json=spec(name=name))
        assert created.status_code == 202, created.text
        assert api.http.get(f"/experiments/{created.json()['id']}").json()["name"] == name


@pytest.mark.parametrize(
    "body, field",
    [
        ({"runs": True}, "runs"),
        ({"runs": 2.5}, "runs"),
        ({"runs": "2"}, "runs"),
        ({"seed": False}, "seed"),
        ({"seed": "7"}, "seed"),
        ({"set": {"robot.joints": True}}, "set.robot.joints"),
        ({"set": {"haea.generations": "10"}}, "set.haea.generations"),
        ({"set": {"sim.t": True}}, "set.sim.t"),
        ({"set": {"network.hidden": [4, True]}}, "set.network.hidden"),
        ({"sweep": {"haea.bits": [4, False]}}, "sweep.haea.bits"),
        ({"name": 5}, "name"),
    ],
)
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
    run_id = "0" * 12 + "-c0-r0"  # well formed, unknown: the body is checked first
    for body, field in (
        ({"random": 1}, "random"),
        ({"frames": "10"}, "frames"),
        ({"seed": True}, "seed"),
        ({"commands": [True, 1.0]}, "commands.0"),
        ({"target": ["1", 2]}, "target.0"),
    ):
        response = api.http.post(f"/runs/{run_id}/trajectory", json=body)
        assert response.status_code == 422, (body, response.text)
        assert field in [p["field"] for p in response.json()["detail"]], (body, response.text)


@pytest.mark.parametrize(
    "path",
    [
        "/experiments/{x}",
        "/experiments/{x}/results",
        "/experiments/{x}/runs",
        "/runs/{x}",
        "/runs/{x}/weights",
        "/runs/{x}/trajectory",
    ],
)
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
    legacy = ExperimentSpec.model_construct(
        **{**ExperimentSpec(protocol=PROTOCOL, runs=1).model_dump(), "name": hostile}
    )
    info, _ = api.store.create_experiment(legacy, 6)
    body = api.http.get(f"/experiments/{info.id}").json()
    assert CONTROL_RE.search(body["name"]) is None and body["name"] == printable(hostile)
    assert body["spec"]["name"] == body["name"]
    stored = api.store.get_experiment(info.id).spec.name
    assert stored == hostile  # nothing stored is changed
    for args in (["list"], ["status", info.id]):
        result = cli(api, *args)
        assert result.exit_code == 0, result.output
        assert CONTROL_RE.search(result.output.replace("\n", "")) is None, repr(result.output)
        assert "\\x1b" in result.output and "[link=http://x]click[/link]" in result.output


def test_cli_errors_are_neutralised_too(api):
    result = CliRunner().invoke(APP, ["status", "0123456789ab", "--server", api.url])
    assert result.exit_code == 1 and "experiment 0123456789ab not found" in result.output
    from services.cli.main import _fail

    with pytest.raises(typer.Exit):
        _fail("bad \x1b[2J thing")
    runner = CliRunner()
    probe = typer.Typer()
    probe.command()(lambda: _fail("bad \x1b[2J\u202e thing"))
    result = runner.invoke(probe, [])
    assert result.exit_code == 1 and re.search(r"\\x1b\[2J\\u202e", result.output), repr(result.output)


@pytest.mark.parametrize("field", ["name", "notes", "tags"])
@pytest.mark.parametrize("label", sorted(HOSTILE))
def test_every_edited_free_text_refuses_them_with_a_422_naming_the_field(api, field, label):
    created = api.http.post("/experiments", json=spec(name="kept")).json()["id"]
    value = HOSTILE[label]
    body = {field: [value] if field == "tags" else value}
    response = api.http.patch(f"/experiments/{created}", json=body)
    if field == "notes" and label in ("newline", "tab"):  # multi-line text keeps tabs and newlines
        assert response.status_code == 200 and response.json()["notes"] == value, response.text
        return
    assert response.status_code == 422, response.text
    assert [p["field"].split(".")[0] for p in response.json()["detail"]] == [field], response.text
    after = api.http.get(f"/experiments/{created}").json()
    assert after["name"] == "kept" and after["notes"] is None and after["tags"] == [] and after["version"] == 1


def test_a_lone_surrogate_sent_as_a_json_escape_is_refused(api):
    before = total(api)
    body = '{"protocol": "%s", "runs": 1, "name": "a\\ud800b"}' % PROTOCOL
    response = api.http.post("/experiments", content=body, headers={"Content-Type": "application/json"})
    assert response.status_code == 422 and response.json()["detail"][0]["field"] == "name", response.text
    assert total(api) == before


def test_every_stored_text_is_escaped_alike_by_the_api_and_the_cli_even_from_before_the_rule(api):
    """Name, notes, tags, the experiment's and a run's error written straight into the SQLite file (as an older
    version or a hand edit could have): every answer of the API carries them escaped by the one rule, the CLI
    prints the same escaped text, and the stored rows are not changed."""
    import json
    import sqlite3

    stored = {
        "name": "n\u200fx\U000e0041",
        "notes": "line one\nrtl \u202e mark \u061c\x1b[2J",
        "tag": "t\u200bag",
        "error": "Traceback\n\tboom \x1b]0;owned\x07 \ufeff",
        "run_error": "run \x9b31m failed \u2066",
    }
    legacy = ExperimentSpec.model_construct(
        **{**ExperimentSpec(protocol=PROTOCOL, runs=1).model_dump(), "name": stored["name"]}
    )
    info, _ = api.store.create_experiment(legacy, 6)
    other, _ = api.store.create_experiment(ExperimentSpec(protocol=PROTOCOL, runs=1, name="other"), 6)
    run_id = f"{info.id}-c0-r0"
    with sqlite3.connect(api.settings.data_dir / "motionlearn.sqlite") as db:
        db.execute(
            "UPDATE experiments SET notes = ?, tags = ?, error = ?, version = version + 1 WHERE id = ?",
            (stored["notes"], json.dumps([stored["tag"]]), stored["error"], info.id),
        )
        db.execute("UPDATE runs SET error = ? WHERE id = ?", (stored["run_error"], run_id))
    escaped = {key: printable(value, lines=key in ("notes", "error", "run_error")) for key, value in stored.items()}
    assert all(CONTROL_RE.search(v.replace("\n", "").replace("\t", "")) is None for v in escaped.values())

    experiment = api.http.get(f"/experiments/{info.id}").json()
    assert (experiment["name"], experiment["spec"]["name"]) == (escaped["name"], escaped["name"])
    assert (experiment["notes"], experiment["tags"], experiment["error"]) == (
        escaped["notes"],
        [escaped["tag"]],
        escaped["error"],
    )
    listed = next(i for i in api.http.get("/experiments").json()["items"] if i["id"] == info.id)
    assert (listed["name"], listed["notes"], listed["tags"], listed["error"]) == (
        escaped["name"],
        escaped["notes"],
        [escaped["tag"]],
        escaped["error"],
    )
    runs = api.http.get(f"/experiments/{info.id}/runs").json()["items"]
    assert next(r for r in runs if r["id"] == run_id)["error"] == escaped["run_error"]
    assert api.http.get(f"/runs/{run_id}").json()["error"] == escaped["run_error"]
    compared = api.http.get("/compare", params={"ids": f"{info.id},{other.id}"}).json()["experiments"][0]
    assert (compared["name"], compared["tags"]) == (escaped["name"], [escaped["tag"]])
    for response in (
        api.http.get(f"/experiments/{info.id}"),
        api.http.get("/experiments"),
        api.http.get(f"/runs/{run_id}"),
    ):
        assert LINES_CONTROL_RE.search(response.content.decode()) is None, response.text[:300]

    shown = cli(api, "status", info.id).output
    for key in ("name", "tag"):
        assert escaped[key] in shown, (key, shown)
    for key in ("notes", "error"):  # multi-line: each line as the API answers it
        assert all(line.strip() in shown for line in escaped[key].split("\n")), (key, shown)
    assert escaped["run_error"] not in shown
    for args in (["status", info.id], ["list"], ["runs", info.id], ["compare", info.id, other.id], ["tag", info.id]):
        result = cli(api, *args)
        assert result.exit_code == 0, (args, result.output)
        assert LINES_CONTROL_RE.search(result.output) is None, (args, repr(result.output))
    assert escaped["name"] in cli(api, "list").output and escaped["tag"] in cli(api, "tag", info.id).output
    with sqlite3.connect(api.settings.data_dir / "motionlearn.sqlite") as db:  # nothing stored is changed
        assert db.execute("SELECT name, notes, error FROM experiments WHERE id = ?", (info.id,)).fetchone() == (
            stored["name"],
            stored["notes"],
            stored["error"],
        )
