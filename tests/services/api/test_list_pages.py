"""The experiment list pages by keyset (issue 28 item 5): ``next_cursor`` / ``next`` walk it without repeats or
gaps while others submit, in every sort and order; a query parameter an operation does not take is a 422 naming
it (``?foo=1``, a cursor that is not one); ``motionlearn list --limit 3`` prints the next page's command."""

from __future__ import annotations

import base64
import shlex
import shutil
import threading

import pytest
import typer
from typer.testing import CliRunner

from motionlearn.core.spec import ExperimentSpec
from services.api.app import create_app
from services.api.pages import MAX_CURSOR_LENGTH, BadCursor, decode_cursor, encode_cursor
from services.cli.main import register
from services.settings import Settings
from services.store.abstract_store import SORT_KEYS
from tests.services.api.test_api import PROTOCOL, spec

APP = typer.Typer()
register(APP)
NAMES = ["beta", "Alpha", "alpha", None, "Émile", "émile", "zed", "Zed", "", "beta", "ß", "a b", None, "apple"]


def create(store, name=None, protocol=PROTOCOL):
    return store.create_experiment(ExperimentSpec(protocol=protocol, runs=1, name=name), 1)[0]


@pytest.fixture
def api(fresh_api):
    return fresh_api


def walk(http, limit: int, **params) -> list[str]:
    """Every id by following next_cursor from the first page (and checking next: the same page)."""
    seen: list[str] = []
    page = http.get("/experiments", params={"limit": limit, **params}).json()
    while True:
        seen += [item["id"] for item in page["items"]]
        if page["next_cursor"] is None:
            assert page["next"] is None
            return seen
        following = http.get(page["next"]).json()
        again = http.get("/experiments", params={"limit": limit, **params, "cursor": page["next_cursor"]}).json()
        assert [i["id"] for i in following["items"]] == [i["id"] for i in again["items"]]
        page = following


@pytest.mark.parametrize("order", ["desc", "asc"])
@pytest.mark.parametrize("sort", SORT_KEYS)
def test_walking_the_cursor_gives_the_whole_list_once_in_every_sort_and_order(api, sort, order):
    """Names with case, accents (SQLite's lower() folds ASCII only), none, ties; two protocols; some cancelled:
    pages of 1, 2 and 5 joined are exactly the list of one big page, each experiment once."""
    for index, name in enumerate(NAMES):
        info = create(api.store, name, protocol=PROTOCOL if index % 3 else "haea-controller")
        if index % 4 == 0:
            api.store.cancel_experiment(info.id)
    whole = api.http.get("/experiments", params={"limit": 500, "sort": sort, "order": order}).json()
    reference = [item["id"] for item in whole["items"]]
    assert len(reference) == len(set(reference)) == len(NAMES) == whole["total"]
    assert whole["next_cursor"] is None and whole["next"] is None
    for limit in (1, 2, 5):
        assert walk(api.http, limit, sort=sort, order=order) == reference, (sort, order, limit)
    if sort == "created":  # an independent reference for the default order: creation time, newest first
        times = [item["created_at"] for item in whole["items"]]
        assert times == sorted(times, reverse=order == "desc")


def test_a_client_walking_the_list_while_others_submit_sees_no_repeat_and_no_gap(api):
    """Newest first, pages of 3: a thread submits through the API all along and the walker submits between its
    pages too; the walk is exactly the experiments there when it began, in order. Offset paging, in the same
    situation, repeats experiments (the old behaviour)."""
    for index in range(17):
        create(api.store, f"before {index}")
    before = [i["id"] for i in api.http.get("/experiments", params={"limit": 500}).json()["items"]]
    stop = threading.Event()
    submitted: list[str] = []

    def submitter():
        import httpx

        with httpx.Client(base_url=api.url, timeout=30) as other:
            while not stop.is_set():
                submitted.append(other.post("/experiments", json=spec(runs=1, name="meanwhile")).json()["id"])

    thread = threading.Thread(target=submitter)
    thread.start()
    try:
        seen: list[str] = []
        page = api.http.get("/experiments", params={"limit": 3}).json()
        while True:
            seen += [item["id"] for item in page["items"]]
            api.http.post("/experiments", json=spec(runs=1, name="between pages"))
            if not page["next"]:
                break
            page = api.http.get(page["next"]).json()
        while len(submitted) < 3:  # the thread did submit while the walk went on
            threading.Event().wait(0.05)
    finally:
        stop.set()
        thread.join(30)
    assert seen == before, (len(seen), len(before))
    assert not set(submitted) & set(seen)

    by_offset: list[str] = []
    for offset in range(0, 9, 3):
        by_offset += [
            i["id"] for i in api.http.get("/experiments", params={"limit": 3, "offset": offset}).json()["items"]
        ]
        api.http.post("/experiments", json=spec(runs=1, name="between offset pages"))
    assert len(set(by_offset)) < len(by_offset)  # offset pages shift under new submissions: repeats


def test_the_old_response_shape_and_offset_still_work(api):
    ids = [create(api.store, f"e{i}").id for i in range(5)]
    page = api.http.get("/experiments", params={"limit": 2, "offset": 4}).json()
    assert set(page) >= {"items", "total", "limit", "offset"}
    assert [i["id"] for i in page["items"]] == [ids[0]] and page["total"] == 5 and page["offset"] == 4
    assert page["next_cursor"] is None
    first = api.http.get("/experiments", params={"limit": 2, "offset": 1}).json()
    assert [i["id"] for i in first["items"]] == ids[::-1][1:3]
    after = api.http.get(first["next"]).json()  # next from an offset page: keyset from there on
    assert [i["id"] for i in after["items"]] == ids[::-1][3:5] and after["offset"] == 0 and after["total"] == 5
    filtered = api.http.get("/experiments", params={"limit": 1, "q": "e", "order": "asc"}).json()
    assert "q=e" in filtered["next"] and "order=asc" in filtered["next"]


def problems(response) -> list[str]:
    assert response.status_code == 422, response.text
    return [p["field"] for p in response.json()["detail"]]


def test_unknown_query_parameters_and_bad_cursors_are_a_422_naming_them(api):
    info = create(api.store, "one")
    create(api.store, "two")
    assert problems(api.http.get("/experiments", params={"foo": 1})) == ["foo"]
    assert problems(api.http.get("/experiments", params={"limt": 5, "limit": 5, "x": ""})) == ["limt", "x"]
    assert "limit" in api.http.get("/experiments", params={"foo": 1}).json()["detail"][0]["msg"]
    for bad in ("abc", "", "a" * 3000, "x\x1by", "WyJjcmVhdGVkIl0", "bm90IGpzb24", "W10"):
        response = api.http.get("/experiments", params={"cursor": bad})
        assert problems(response) == ["cursor"], bad
        assert bad[:20] not in response.text or len(bad) < 4, response.text  # not echoed back
    deep = b"[" * 1400  # deeper than json's recursion limit: a 422, not a RecursionError's 500
    far = b'["created","desc",null,"9999-12-31T23:59:59-05:00","0123456789ab"]'  # past year 9999 in UTC
    early = b'["name","asc","x","0001-01-01T00:00:00+05:00","0123456789ab"]'
    for raw, sort in ((deep, "created"), (far, "created"), (early, "name")):
        cursor = base64.urlsafe_b64encode(raw).decode().rstrip("=")
        order = "asc" if sort == "name" else "desc"
        assert problems(api.http.get("/experiments", params={"cursor": cursor, "sort": sort, "order": order})) == [
            "cursor"
        ], raw[:40]
    cursor = api.http.get("/experiments", params={"limit": 1}).json()["next_cursor"]
    assert problems(api.http.get("/experiments", params={"cursor": cursor, "sort": "name"})) == ["cursor"]
    assert problems(api.http.get("/experiments", params={"cursor": cursor, "order": "asc"})) == ["cursor"]
    assert problems(api.http.get("/experiments", params={"cursor": cursor, "offset": 3})) == ["offset"]
    assert api.http.get("/experiments", params={"cursor": cursor, "offset": 0}).status_code == 200
    for path in (
        f"/experiments/{info.id}",
        f"/experiments/{info.id}/runs",
        "/healthz",
        "/protocols",
        f"/compare?ids={info.id}",
    ):
        joiner = "&" if "?" in path else "?"
        assert problems(api.http.get(f"{path}{joiner}bogus=1")) == ["bogus"], path
    assert api.http.get(f"/experiments/{info.id}", params={"wait": 0}).status_code == 200  # declared ones pass
    assert api.http.get("/ui", params={"utm_source": "x"}).status_code == 200  # pages take any query


def test_the_document_states_the_422_of_an_unknown_query_parameter_on_every_operation():
    doc = create_app(Settings(data_dir="/nonexistent")).openapi()
    problems_ref = {"$ref": "#/components/schemas/ValidationProblems"}
    for path, operations in doc["paths"].items():
        for method, op in operations.items():
            response = op["responses"]["422"]
            assert response["content"]["application/json"]["schema"] == problems_ref, (method, path)
            assert "does not take" in response["description"], (method, path)


def test_an_unauthorised_request_is_a_401_whatever_its_parameters(tmp_path, migrated_db, live_server):
    shutil.copy(migrated_db, tmp_path / "motionlearn.sqlite")
    with live_server(Settings(data_dir=tmp_path, api_token="s3cret", protect_reads=True)) as api:
        assert api.http.get("/experiments", params={"foo": 1}).status_code == 401
        assert api.http.post("/experiments", params={"foo": 1}, json=spec()).status_code == 401
        authorised = {"Authorization": "Bearer s3cret"}
        assert problems(api.http.get("/experiments", params={"foo": 1}, headers=authorised)) == ["foo"]


def test_the_cursor_codec_round_trips_and_refuses_other_sorts():
    from datetime import datetime, timezone

    position = ("émile \u4e2d", datetime(2026, 12, 24, 21, 0, 1, 123456, tzinfo=timezone.utc), "0123456789ab")
    cursor = encode_cursor("name", "asc", position)
    assert decode_cursor(cursor, "name", "asc") == position
    with pytest.raises(BadCursor, match="sort=name&order=asc"):
        decode_cursor(cursor, "name", "desc")
    created = encode_cursor("created", "desc", (position[1], position[1], position[2]))
    assert decode_cursor(created, "created", "desc") == (position[1], position[1], position[2])
    longest = encode_cursor("name", "desc", ("\U0001d11e" * 200, position[1], position[2]))  # 200 x 4 bytes
    assert len(longest) <= MAX_CURSOR_LENGTH and decode_cursor(longest, "name", "desc")[0] == "\U0001d11e" * 200
    surrogate = base64.urlsafe_b64encode(b'["name","asc","\\ud800","2026-12-24T21:00:01+00:00","0123456789ab"]')
    with pytest.raises(BadCursor):  # a lone surrogate (JSON's escape) SQLite cannot bind
        decode_cursor(surrogate.decode().rstrip("="), "name", "asc")


def test_list_prints_the_command_of_the_next_page_and_that_command_gives_it(api):
    ids = [create(api.store, f"exp {i}").id for i in range(7)]
    newest_first = ids[::-1]
    seen: list[str] = []
    args = ["list", "--limit", "3", "--server", api.url]
    for _ in range(5):  # each time the printed command as it is, --server included
        result = CliRunner().invoke(APP, args, env={"COLUMNS": "200", "MOTIONLEARN_URL": None})
        assert result.exit_code == 0, result.output
        seen += [i for i in newest_first if i in result.stdout]
        more = [line for line in result.stderr.splitlines() if line.startswith("more: ")]
        if not more:
            break
        words = shlex.split(more[0].removeprefix("more: "))
        assert words[:2] == ["motionlearn", "list"] and "--cursor" in words and words[2:4] == ["--limit", "3"]
        assert words[words.index("--server") + 1] == api.url
        args = words[1:]
    assert seen == newest_first
    # the server from the environment stays there, and the token is never printed
    quiet = CliRunner().invoke(
        APP, ["list", "--limit", "3"], env={"MOTIONLEARN_URL": api.url, "MOTIONLEARN_API_TOKEN": "t0ken-secret"}
    )
    assert quiet.exit_code == 0, quiet.output
    line = quiet.stderr.splitlines()[-1]
    assert line.startswith("more: motionlearn list --limit 3 --cursor ") and "t0ken" not in quiet.output, line
    filtered = CliRunner().invoke(
        APP, ["list", "--limit", "1", "-q", "exp", "--sort", "name", "--asc", "--server", api.url]
    )
    words = shlex.split(filtered.stderr.splitlines()[-1].removeprefix("more: "))
    assert words[2:9] == ["--query", "exp", "--sort", "name", "--asc", "--limit", "1"], words
    both = CliRunner().invoke(APP, ["list", "--cursor", "abc", "--offset", "2", "--server", api.url])
    assert both.exit_code == 2 and both.output.count("\n") == 1
    bad = CliRunner().invoke(APP, ["list", "--cursor", "abc", "--server", api.url])
    assert bad.exit_code == 2 and "cursor" in bad.output and "Traceback" not in bad.output
