"""What the API answers to input that is not a spec it can run (issue 28, item 2), over real HTTP.

- A body sent with another media type than JSON (``curl -d`` sends form-urlencoded) is a 415 that says
  what to send, before any parsing; JSON with parameters or a ``+json`` type is read.
- A body that does not decode names why: the field holding an integer of more digits than Python reads,
  the nesting limit, the byte that is not UTF-8.
- Numbers a run would turn into NaN or infinity are refused naming the field (the fields were found by
  tests/core/test_spec_finite.py); a cross-field rule names the field at fault (``set.sim.dt``, not ``set.sim``).
- An error repeats at most a short prefix of its input (motionlearn.core.text.SHORT_ECHO).
"""

from __future__ import annotations

import json
import shutil

import pytest

from motionlearn.core.text import SHORT_ECHO
from services.api.body import MAX_INT_DIGITS, MAX_NESTING
from services.api.routes.experiments import SHORT_PATH
from services.settings import Settings

SPEC = {"protocol": "haea-grid", "runs": 1, "seed": 3}


@pytest.fixture(scope="module")
def api(tmp_path_factory, migrated_db, live_server):
    folder = tmp_path_factory.mktemp("input")
    shutil.copy(migrated_db, folder / "motionlearn.sqlite")
    with live_server(Settings(data_dir=folder)) as server:
        yield server


def post(api, path: str, content: bytes | str, content_type: str | None = "application/json"):
    headers = {"Content-Type": content_type} if content_type else {}
    return api.http.post(path, content=content, headers=headers)


def problems(response) -> list[dict]:
    assert response.status_code == 422, response.text
    return response.json()["detail"]


@pytest.mark.parametrize(
    "path",
    ["/experiments", "/experiments/estimate", "/experiments/0123456789ab", "/runs/0123456789ab-c0-r0/trajectory"],
)
@pytest.mark.parametrize(
    "content_type",
    ["application/x-www-form-urlencoded", "text/plain", "multipart/form-data; boundary=x", "application/xml"],
)
def test_a_body_of_another_media_type_is_a_415_saying_what_to_send(api, path, content_type):
    method = "PATCH" if path == "/experiments/0123456789ab" else "POST"
    response = api.http.request(method, path, content=json.dumps(SPEC), headers={"Content-Type": content_type})
    assert response.status_code == 415, response.text
    detail = response.json()["detail"]
    assert "Content-Type: application/json" in detail and content_type.split(";")[0] in detail
    assert api.store.list_experiments()[1] == 0


def test_curl_d_gets_the_415(api):
    """What ``curl -d '{...}'`` sends: form-urlencoded, the JSON as the body."""
    response = api.http.post("/experiments", data={json.dumps(SPEC): ""})
    assert response.status_code == 415 and "curl" in response.json()["detail"]


@pytest.mark.parametrize(
    "content_type",
    ["application/json", "application/json; charset=utf-8", "Application/JSON", "application/merge-patch+json"],
)
def test_json_media_types_and_none_are_read(api, content_type):
    response = post(api, "/experiments/estimate", json.dumps(SPEC), content_type)
    assert response.status_code == 200, response.text


def test_a_body_without_content_type_gets_the_415(api):
    response = post(api, "/experiments/estimate", json.dumps(SPEC), None)
    assert response.status_code == 415 and "no Content-Type" in response.json()["detail"], response.text


def test_a_long_content_type_is_not_echoed_whole(api):
    response = post(api, "/experiments", json.dumps(SPEC), "text/" + "x" * 5000)
    assert response.status_code == 415 and len(response.text) < 400, response.text


def test_an_integer_of_too_many_digits_names_its_field(api):
    body = '{"protocol": "haea-grid", "runs": 1, "set": {"sim.dt": ' + "9" * 5000 + "}}"
    [problem] = problems(post(api, "/experiments", body))
    assert problem["loc"] == ["body", "set", "sim.dt"] and problem["field"] == "set.sim.dt", problem
    assert f"{MAX_INT_DIGITS}" in problem["msg"] and "5000 digits" in problem["msg"]
    assert "9" * 50 not in json.dumps(problem)


def test_deep_nesting_names_the_limit(api):
    body = '{"protocol": "haea-grid", "set": {"robot.link_lengths": ' + "[" * 10_000 + "]" * 10_000 + "}}"
    [problem] = problems(post(api, "/experiments", body))
    assert f"limit is {MAX_NESTING}" in problem["msg"] and "10002 levels" in problem["msg"], problem


def test_a_body_that_is_not_utf8_says_the_byte(api):
    [problem] = problems(post(api, "/experiments", b'{"protocol": "\xff"}'))
    assert "not UTF-8 (byte 14)" in problem["msg"], problem


def test_syntax_errors_stay_pydantic_json_invalid(api):
    [problem] = problems(post(api, "/experiments", b"{not json"))
    assert problem["type"] == "json_invalid"


@pytest.mark.parametrize(
    "field, value, needle",
    [
        ("controller.gain", 1e308, "less than or equal to"),
        ("network.learning_rate", 1e6, "less than or equal to"),
        ("network.init_range", 1e308, "less than or equal to"),
        ("network.sigma", 1e-300, "greater than or equal to"),
        ("robot.plant.a1", 1e12, "less than or equal to"),
        ("robot.plant.a1", 1e5, "RK4"),  # within the bound, and RK4 at sim.dt = 0.01 grows each step
        ("robot.plant.a0", 1e5, "RK4"),
        ("seeded.threshold_init", [100, 10], "lo <= hi"),
        ("robot.joint_limit", 5e-324, "greater than or equal to"),  # a replay from 180 degrees: 180 / 5e-324
        ("robot.link_lengths", [1e300, 80, 80], "less than or equal to"),
    ],
)
def test_numbers_a_run_turns_into_nan_are_refused_naming_the_field(api, field, value, needle):
    response = post(api, "/experiments", json.dumps({**SPEC, "set": {field: value}}))
    [problem] = problems(response)
    assert problem["field"] in (f"set.{field}", f"set.{field}.0") and needle in problem["msg"], problem
    assert api.store.list_experiments()[1] == 0


@pytest.mark.parametrize(
    "values, field",
    [
        ({"robot.joint_limit": 0.001}, "set.robot.joint_limit"),  # 3 links within 0.001 degrees of home
        ({"robot.joints": 1, "targets.tolerance": 1e-9}, "set.targets.tolerance"),  # one arc, 1e-9 mu around it
    ],
)
def test_a_workspace_too_thin_for_its_sampler_is_refused_before_any_run(api, values, field):
    """Old code: 202, then every run failed three times drawing its targets (issue 28's property test found it)."""
    stored = api.store.list_experiments()[1]
    [problem] = problems(post(api, "/experiments", json.dumps({"protocol": "nn-dependent", "set": values})))
    assert problem["field"] == field and "too thin for the tolerance" in problem["msg"], problem
    assert "targets.sampler 'joint-space'" in problem["msg"]
    assert api.store.list_experiments()[1] == stored
    joint_space = {**values, "targets.sampler": "joint-space"}  # keeps every draw: nothing to refuse
    assert post(api, "/experiments", json.dumps({"protocol": "nn-dependent", "set": joint_space})).status_code == 202


def test_sim_dt_unstable_for_the_plant_names_sim_dt(api):
    [problem] = problems(post(api, "/experiments", json.dumps({**SPEC, "set": {"sim.dt": 0.5}})))
    assert problem["field"] == "set.sim.dt" and "RK4" in problem["msg"], problem


def test_sim_dt_error_names_sim_dt_and_no_long_number(api):
    [problem] = problems(post(api, "/experiments", json.dumps({**SPEC, "set": {"sim.dt": 1e-80}})))
    assert problem["field"] == "set.sim.dt", problem
    assert max(len(w) for w in problem["msg"].split()) < 30, problem


def test_an_unknown_protocol_name_is_echoed_short(api):
    name = "p" * 5000
    response = api.http.get(f"/protocols/{name}")
    assert response.status_code == 404 and len(response.text) < 600, response.text[:300]
    assert "p" * (SHORT_ECHO + 1) not in response.text


def test_a_long_unknown_field_is_echoed_short(api):
    key = "haea." + "x" * 5000
    [problem] = problems(post(api, "/experiments", json.dumps({**SPEC, "set": {key: 1}})))
    assert "x" * (SHORT_PATH + 1) not in json.dumps(problem), problem["msg"][:200]


def test_a_sweep_repeating_a_value_is_refused(api):
    [problem] = problems(post(api, "/experiments", json.dumps({**SPEC, "sweep": {"haea.bits": [3, 4, 3]}})))
    assert problem["field"] == "sweep" and "repeats the value 3" in problem["msg"], problem


def test_compare_refuses_a_repeated_id(api):
    response = api.http.get("/compare", params={"ids": "0123456789ab,0123456789ab"})
    assert response.status_code == 422 and "twice" in response.text


@pytest.mark.parametrize(
    "body, field",
    [
        ({"target": [2.7e36, 0]}, "target.0"),
        ({"commands": [500.0]}, "commands.0"),
        ({"start_deg": [0.0] * 9}, "start_deg"),
        ({"random": True, "target": [10, 10]}, "random"),
    ],
)
def test_trajectory_bounds_the_schema_states(api, body, field):
    response = api.http.post("/runs/0123456789ab-c0-r0/trajectory", json=body)
    if field == "random":  # the cross-field rule: the run is looked up first, then the request checked
        assert response.status_code in (404, 422), response.text
        return
    [problem] = problems(response)
    assert problem["field"] == field, problem
