"""The ``motionlearn`` commands that find, tag and compare experiments on a server (``list``, ``tag``, ``compare``).

They are clients of ``GET /experiments`` (filters, text search, sorting), ``PATCH /experiments/{id}`` and
``GET /compare``; every text that came from the server is printed through ``cli_common.text`` (no control
character reaches the terminal).
"""

from __future__ import annotations

import json
import math
import os
import shlex
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from motionlearn.report.tables import Column, print_table
from motionlearn.report.tables import console as table_console
from motionlearn.core.text import printable
from services.cli.common import (
    DEFAULT_URL,
    ExperimentIdArg,
    ExperimentIdsArg,
    RunIdArg,
    ServerOpt,
    SomeExperimentIdsArg,
    TokenOpt,
    client,
    fail,
    text,
    when,
)


def _progress(item: dict[str, Any]) -> str:
    p = item["progress"]
    return f"{p['runs_done']}/{p['runs_total']}"


def list_(
    status_: Annotated[
        Optional[str],
        typer.Option("--status", help="queued, running, succeeded, failed or cancelled", show_default=False),
    ] = None,
    protocol: Annotated[
        Optional[str], typer.Option("--protocol", "-p", help="only this protocol's experiments", show_default=False)
    ] = None,
    tag: Annotated[
        Optional[str], typer.Option("--tag", "-t", help="only experiments with this tag", show_default=False)
    ] = None,
    query: Annotated[
        Optional[str], typer.Option("--query", "-q", help="a word of the name, the notes or the id", show_default=False)
    ] = None,
    filter_: Annotated[
        Optional[str],
        typer.Option(
            "--filter",
            "-f",
            show_default=False,
            help="terms joined by and: params.<key> (a cell's value), metrics.<name> (a cell's mean over its succeeded "
            "runs), tag / tags.<key>, status, protocol, name, id, created, updated, finished; e.g. "
            "\"params.robot.joints = 3 and metrics.DT_m < 30 and status = 'finished'\". An experiment matches "
            "when one of its cells satisfies every params and metrics term; those cells are shown. Grammar: "
            "docs/api.md",
        ),
    ] = None,
    sort: Annotated[
        str,
        typer.Option(
            "--sort",
            help="created, name, protocol, status or metrics.<name> (by the "
            "matching cells' smallest mean with --asc, largest without; none last)",
        ),
    ] = "created",
    ascending: Annotated[bool, typer.Option("--asc", help="ascending (default: descending, newest first)")] = False,
    limit: Annotated[int, typer.Option("--limit", min=1, max=500, help="experiments per page")] = 20,
    cursor: Annotated[
        Optional[str],
        typer.Option(
            "--cursor", help="the page after this cursor (printed under the previous page)", show_default=False
        ),
    ] = None,
    offset: Annotated[
        int,
        typer.Option("--offset", min=0, help="skip this many (by position; --cursor is stable while others submit)"),
    ] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="print the JSON document")] = False,
    server: ServerOpt = DEFAULT_URL,
    token: TokenOpt = None,
) -> None:
    """List experiments (newest first), filtered by status, protocol, tag, a word of their name or notes
    (--query), or a --filter over parameters, metrics, tags, status, protocol and dates
    (--filter "metrics.DT_m < 30" --sort metrics.DT_m --asc); a page at a time, the command for the next page
    printed under it. A bad filter term: one line naming it, exit 2."""
    if cursor is not None and offset:
        fail("--cursor and --offset exclude each other", 2)
    with client(server, token) as api:
        page = api.experiments(
            status=status_,
            limit=limit,
            offset=offset,
            protocol=protocol,
            tag=tag,
            query=query,
            sort=sort,
            order="asc" if ascending else "desc",
            cursor=cursor,
            filter=filter_,
        )
    if as_json:
        typer.echo(json.dumps(page, indent=1))
        return
    count = len(page["items"])
    shown = "none" if not count else f"{count} after the cursor" if cursor else f"{offset + 1}-{offset + count}"
    cells = _matching(page.get("cells"))
    columns = [
        Column("id"),
        Column("name"),
        Column("protocol"),
        Column("status"),
        Column("runs", "right"),
        Column("tags", optional=True),
        Column("created", optional=True),
        *([Column("cells")] if cells else []),
    ]
    print_table(
        columns,
        [
            [
                item["id"],
                item["name"] or "",
                item["protocol"],
                item["status"],
                _progress(item),
                " ".join(item.get("tags") or ()),
                when(item["created_at"]),
                *([cells.get(item["id"], "")] if cells else []),
            ]
            for item in page["items"]
        ],
        title=f"experiments ({shown} of {page['total']})",
    )
    if page.get("next_cursor"):
        words = [
            "motionlearn",
            "list",
            *_options(
                status=status_,
                protocol=protocol,
                tag=tag,
                query=query,
                filter=filter_,
                sort=None if sort == "created" else sort,
            ),
            *(["--asc"] if ascending else []),
            *(["--limit", str(limit)] if limit != 20 else []),
            *(["--server", server] if server not in (DEFAULT_URL, os.environ.get("MOTIONLEARN_URL")) else []),
            "--cursor",
            page["next_cursor"],
        ]  # never the token: it stays where it came from
        typer.echo(text("more: " + " ".join(shlex.quote(w) for w in words)).plain, err=True)


def _matching(cells: list[dict[str, Any]] | None) -> dict[str, str]:
    """Per experiment, its matching cells as 'label (runs): metric mean …', separated by '; ' (a table cell wraps
    between words; a newline would reach the terminal escaped)."""
    out: dict[str, list[str]] = {}
    for c in cells or ():
        means = " ".join(f"{m} {_number(v)}" for m, v in c["metrics"].items())
        out.setdefault(c["experiment"], []).append(
            f"{c['label']} ({c['runs']} run{'' if c['runs'] == 1 else 's'})" + (f": {means}" if means else "")
        )
    return {experiment: "; ".join(lines) for experiment, lines in out.items()}


def _options(**values: str | None) -> list[str]:
    return [word for key, value in values.items() if value is not None for word in (f"--{key}", value)]


def tag(
    experiment_id: ExperimentIdArg,
    tags: Annotated[
        Optional[list[str]], typer.Argument(help="tags to add (letters, digits and _ . : / + -)", show_default=False)
    ] = None,
    remove: Annotated[
        Optional[list[str]], typer.Option("--remove", "-r", help="a tag to take off (repeatable)", show_default=False)
    ] = None,
    clear: Annotated[bool, typer.Option("--clear", help="take every tag off first")] = False,
    name: Annotated[Optional[str], typer.Option("--name", help="rename the experiment", show_default=False)] = None,
    notes: Annotated[
        Optional[str], typer.Option("--notes", help="replace its notes ('' clears them)", show_default=False)
    ] = None,
    server: ServerOpt = DEFAULT_URL,
    token: TokenOpt = None,
) -> None:
    """Tag an experiment (and rename it or set its notes): `motionlearn tag ID week-51 baseline`."""
    with client(server, token) as api:
        info, _ = api.experiment(experiment_id)
        current = [] if clear else list(info.get("tags") or [])
        wanted = [t for t in current + list(tags or []) if t not in set(remove or [])]
        fields: dict[str, Any] = {}
        if wanted != list(info.get("tags") or []):
            fields["tags"] = list(dict.fromkeys(wanted))
        if name is not None:
            fields["name"] = name or None
        if notes is not None:
            fields["notes"] = notes or None
        updated = api.update(experiment_id, **fields) if fields else info
    typer.echo(
        text(
            f"{updated['id']}: tags {' '.join(updated['tags']) or '(none)'}"
            + (f"; name {updated['name']}" if name is not None else "")
            + ("; notes set" if notes else "; notes cleared" if notes == "" else "")
        ).plain
    )


def _number(value: float | None) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:.4g}"


TEST_MARKS = {"paired t interval, Wilcoxon signed-rank p": "Wilcoxon", "Welch t interval and p": "Welch"}
"""The word after a p-value that names its test (each said in full under the table); stats.FEW, here so that
the CLI's start-up does not load the science."""
FEW = 5


def _delta(difference: float | None, test: dict[str, Any] | None, used: set[str]) -> str:
    """'Δ [lo, hi] p=…' + the test's mark (``used`` collects the tests shown) + '!' below FEW runs."""
    if test is None or test.get("ci95") is None:
        return _number(difference) + ("!" if test and test.get("warning") else "")
    used.add(test["test"])
    lo, hi = test["ci95"]
    p = test["p"]
    return (
        f"{_number(difference)} [{_number(lo)}, {_number(hi)}] p={'-' if p is None else f'{p:.2g}'}"
        f" {TEST_MARKS.get(test['test'], test['test'])}{'!' if test.get('warning') else ''}"
    )


def compare(
    experiment_ids: ExperimentIdsArg,
    as_json: Annotated[bool, typer.Option("--json", help="print the JSON document")] = False,
    server: ServerOpt = DEFAULT_URL,
    token: TokenOpt = None,
) -> None:
    """Experiments side by side: the spec fields that differ, and each metric's mean ± std per cell with the
    difference from the first experiment."""
    if len(experiment_ids) < 2:
        fail("compare needs at least two experiment ids", 2)
    with client(server, token) as api:
        body = api.compare(experiment_ids)
    if as_json:
        typer.echo(json.dumps(body, indent=1))
        return
    from motionlearn.report.compare import flatten  # start-up time: the science once a comparison is printed

    console = table_console()
    experiments = body["experiments"]
    heads = [f"{e['id']} {e['name'] or ''}".strip() for e in experiments]
    specs = [flatten(e["spec"]) for e in experiments]  # the dotted paths `differences` names
    if body["differences"]:
        print_table(
            [Column("field")] + [Column(head, optional=i > 1) for i, head in enumerate(heads)],
            [[field, *(json.dumps(spec.get(field)) for spec in specs)] for field in body["differences"]],
            title="the specs differ in",
        )
    else:
        console.print(text("the specs are the same"))
    if not body["rows"]:
        console.print(text("no results to compare yet (no run has succeeded in at least one of them)"))
        return
    columns = [Column("cell"), Column("metric")]
    for i, head in enumerate(heads):
        columns.append(Column(head, "right", optional=i > 1))
        if i:
            columns.append(Column(f"Δ {i} [95 % CI] p" if len(heads) > 2 else "Δ [95 % CI] p", "right", optional=i > 1))
    cells_rows = []
    used: set[str] = set()
    few = False
    for row in body["rows"]:
        cells = []
        tests = row.get("tests") or []
        for i, value in enumerate(row["values"]):
            cells.append("-" if value is None else f"{_number(value['mean'])} ± {_number(value['std'])} ({value['n']})")
            if i:
                cells.append(_delta(row["difference"][i], tests[i] if i < len(tests) else None, used))
                few = few or bool(i < len(tests) and tests[i] and tests[i]["warning"])
        group = row.get("group")
        where = row["label"] + (" " + " ".join(f"{k}={v}" for k, v in group.items()) if group else "")
        cells_rows.append([where, row["metric"], *cells])
    print_table(columns, cells_rows, title="mean ± std (n) per cell; Δ = difference from the first, [95 % interval], p")
    for mark, name in ((m, n) for n, m in TEST_MARKS.items() if n in used):
        console.print(
            text(
                f"{mark}: {name}"
                + (" (the runs paired by index: the same seed)" if mark == "Wilcoxon" else " (other seeds: unpaired)")
            )
        )
    if few:
        console.print(text(f"! fewer than {FEW} runs on a side: the interval is wide and the test has little power"))


def export(
    experiment_ids: SomeExperimentIdsArg,
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="file to write (default: standard output)")] = None,
    server: ServerOpt = DEFAULT_URL,
    token: TokenOpt = None,
) -> None:
    """The experiments' succeeded runs in long form, as CSV: one line per run, group and metric, each parameter
    its own column (experiment, protocol, cell, label, run, run_id, seed, group.*, param.*, metric, value)."""
    if len(experiment_ids) > 10:
        fail(f"export takes at most 10 experiment ids, not {len(experiment_ids)}", 2)
    if out is not None and out.is_dir():
        fail(f"--out {out}: a folder, not a file", 2)
    if out is not None and not out.parent.is_dir():
        fail(f"--out {out}: its folder {out.parent} does not exist", 2)
    with client(server, token) as api:
        body = api.export_csv(experiment_ids)
    if out is None:
        # CSV lines end in \r\n; anything else a value holds is escaped before it reaches the terminal
        typer.echo("\r\n".join(printable(line) for line in body.split("\r\n")), nl=False)
        return
    out.write_text(body, encoding="utf-8", newline="")
    lines = max(0, body.count("\r\n") - 1)
    typer.echo(
        printable(f"{out}: {lines} lines (runs x groups x metrics) of {len(experiment_ids)} experiment(s)"), err=True
    )


FIGURE_SUFFIXES = (".png", ".svg")  # matplotlib picks the format from the suffix


def plot(
    experiment_ids: SomeExperimentIdsArg,
    x: Annotated[
        str,
        typer.Option(
            "--x", help="the parameter on the x axis: param.<path> (e.g. param.robot.joints), protocol, label or seed"
        ),
    ],
    metric: Annotated[str, typer.Option("--metric", "-m", help="the metric on the y axis (e.g. DT_m)")],
    out: Annotated[
        Optional[Path],
        typer.Option(
            "--out",
            "-o",
            help="the figure to write, *.png or *.svg (a vector drawing) by its suffix (default: print the table)",
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the JSON document")] = False,
    server: ServerOpt = DEFAULT_URL,
    token: TokenOpt = None,
) -> None:
    """A metric against a parameter across experiments: each run a point, per value its mean and 95 % interval;
    a table, or with --out a PNG or an SVG figure (by the file's suffix)."""
    if out is not None:
        _figure_out(out)
    with client(server, token) as api:
        body = api.across(experiment_ids, x, metric)
    if as_json:
        typer.echo(json.dumps(body, indent=1))
        return
    if out is not None:
        from motionlearn.report.across import across_figure  # start-up time: matplotlib once a figure is drawn
        from motionlearn.study.plotting import unit_label

        across_figure(body, out, unit_label(metric))
        typer.echo(
            printable(f"{out}: {metric} against {x}, {len(body['points'])} runs, {len(body['values'])} values"),
            err=True,
        )
        return
    rows = [
        [
            str(v["x"]),
            str(v["n"]),
            _number(v["mean"]),
            _number(v["std"]),
            "-" if v["ci95"] is None else f"[{_number(v['ci95'][0])}, {_number(v['ci95'][1])}]",
        ]
        for v in body["values"]
    ]
    print_table(
        [Column(head, "right") for head in (x, "runs", "mean", "std", "95 % interval")],
        rows,
        title=f"{metric} against {x}: mean [95 % interval] over runs",
    )


def _figure_out(out: Path) -> None:
    """--out names a PNG or SVG file in an existing folder (exit 2 otherwise, before any request)."""
    if out.is_dir() or not out.parent.is_dir():
        fail(
            f"--out {out}: " + ("a folder, not a file" if out.is_dir() else f"its folder {out.parent} does not exist"),
            2,
        )
    if out.suffix.lower() not in FIGURE_SUFFIXES:
        fail(f"--out {out}: the figure is a PNG or an SVG (name it *.png or *.svg), not {out.suffix or 'no suffix'}", 2)


def jumps(
    run_id: RunIdArg,
    out: Annotated[Path, typer.Option("--out", "-o", help="the figure to write, *.png or *.svg by its suffix")],
    server: ServerOpt = DEFAULT_URL,
    token: TokenOpt = None,
) -> None:
    """One network run's incoherence: each training sample's commands against its nearest sample's (the jump),
    per joint, and the jumps' histogram; reports draw it for each cell's median run, this for any run."""
    _figure_out(out)
    with client(server, token) as api:
        run = api.run(run_id)
        body, _ = api.experiment(run["experiment_id"])
    trained = (run.get("records") or {}).get("trained") or []
    if run["status"] != "succeeded" or not trained:
        why = f"is {run['status']}" if run["status"] != "succeeded" else "has no training records"
        fail(f"run {run_id} {why}: no training samples to compare (a succeeded run of a network protocol has them)")
    from motionlearn.core.spec import ExperimentSpec  # start-up time: pydantic's models only for this command
    from motionlearn.study.experiment import plan  # start-up time: the protocols' registry, as above
    from motionlearn.study.figures import cell_name, jumps_figure  # start-up time: matplotlib once a figure is drawn
    from motionlearn.study.plotting import save_as  # start-up time: as above

    assert body is not None  # no ETag was sent: never a 304
    try:
        cell = plan(ExperimentSpec.model_validate(body["spec"]))[run["cell_index"]]
    except (ValueError, IndexError) as exc:  # a spec this client cannot plan (a server's plug-in, a newer version)
        fail(f"run {run_id}: its experiment's spec is not one this client can plan ({exc})")
    dt = (run.get("metrics") or {}).get("DT_m")
    dt_text = "" if dt is None else f", DT_m {dt:.1f} mu"
    try:
        fig = jumps_figure(
            trained,
            float(cell.config.robot.joint_limit),
            f"Training samples against their nearest neighbour's commands: {body['spec']['protocol']} run "
            f"{run['run_index']}{dt_text}, {cell_name(cell.overrides)}",
        )
    except ValueError as exc:
        fail(f"run {run_id}: {exc}")
    save_as(fig, out)
    final = sum(1 for r in trained if r.get("outcome") == "accepted")
    typer.echo(printable(f"{out}: the {final} samples of run {run_id}'s final training set"), err=True)


def register(app: typer.Typer) -> None:
    app.command("list")(list_)
    app.command("tag")(tag)
    app.command("compare")(compare)
    app.command("export")(export)
    app.command("plot")(plot)
    app.command("jumps")(jumps)
