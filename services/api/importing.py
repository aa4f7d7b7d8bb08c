"""``motionlearn import REPORT_DIR``: a committed report's experiments into a service's store, so that ``list``,
``results``, ``compare`` and the dashboard see them (issue 27 item 4, "one place").

Two halves, one path:

- ``report_documents(folder)`` (the CLI's side) reads a report folder: ``results.json`` of ``motionlearn
  reproduce`` (format ``motionlearn.reproduce/1``: per protocol its spec, cells and table rows, each metric
  with its per-run ``values``) or ``finished.json`` of ``motionlearn ablate`` (``motionlearn.ablate-finished/1``:
  per experiment its spec and each run's metrics), and makes one ``ImportDocument`` per experiment;
- ``prepare(document)`` (the store's side: ``POST /experiments/import`` and ``--data-dir`` both call it, then
  ``services.store.imported.import_experiment``) checks it against the protocols of *this* installation and
  rebuilds each run's ``RunResult``: a row without a group gives the run's ``metrics``, a row with one its
  ``groups`` entry, the i-th value being run i's (a report's rows hold every run of a succeeded experiment,
  in run order). ``motionlearn.study.experiment.summarize`` of those runs is the report's table again.

An imported experiment is ``succeeded`` with succeeded runs, named and tagged after its report
(``report:<folder>``, ``imported``), its notes saying where it came from. Importing is idempotent: the
experiment's idempotency key is ``import-<sha256 of its spec and every run's numbers>``, so importing the same
numbers again (the same report, or another that carried them) adds nothing. Existing rows are never changed.

The configuration: a report states its spec, which resolves through today's defaults. Where a report's
assumptions table records the value a field had in this protocol's cells (``fitness.t_mmax = joint-limit``
in the reports made before MODEL.md section 2 changed the default) and today's default differs, the imported
spec sets that value (``set``), so that the stored spec names the configuration the numbers came from; the
notes list those fields. A report whose cells recorded their configuration digest (``motionlearn.core.digest``) is
compared with what the spec resolves to here, and the notes say whether it matches.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, cast

from pydantic import BaseModel, Field, ValidationError

from motionlearn.core.digest import config_digest
from motionlearn.core.network import other_learner_paths
from motionlearn.study.experiment import plan
from motionlearn.study.protocols.registry import PROTOCOLS
from motionlearn.core.results import RunResult, json_finite, jsonable

from motionlearn.core.spec import ExperimentSpec
from motionlearn.core.paths import SpecError, get_path
from motionlearn.core.text import printable
from services.api.schemas import SummaryRow

IMPORT_FORMAT = "motionlearn.import/1"
REPORT_FILE, REPORT_FORMAT = (
    "results.json",
    "motionlearn.reproduce/1",
)  # = motionlearn.report.study_report.REPORT_FORMAT
LEDGER_FILE, LEDGER_FORMAT = "finished.json", "motionlearn.ablate-finished/1"  # = services.studies.ablate's
KEY_PREFIX = "import-"
IMPORTED_TAG = "imported"
MAX_ROWS = 100_000
MAX_RUNS = 1_000_000


class ImportProblem(ValueError):
    """What is wrong with a report or an import document, naming the file (if any) and the field."""

    def __init__(self, field: str, message: str, file: str | None = None):
        self.field, self.message, self.file = field, message, file
        where = ": ".join(x for x in (file, field) if x)
        super().__init__(f"{where}: {message}" if where else message)


# ------------------------------------------------------------------ the document (the API's body)


class ImportCell(BaseModel):
    index: int = Field(ge=0, le=1_000_000)
    label: str | None = Field(None, max_length=10_000)
    params: dict[str, Any] = Field(default_factory=dict, description="the fields the cell sets")
    config_digest: str | None = Field(None, max_length=64, description="motionlearn.core.digest of its resolved config")


class ImportRun(BaseModel):
    cell: int = Field(ge=0, le=1_000_000)
    run: int = Field(ge=0, le=1_000_000)
    metrics: dict[str, float | None] = Field(description="the run's metrics (null: NaN or inf)")


class ImportSeconds(BaseModel):
    cell: int = Field(ge=0, le=1_000_000)
    values: list[float | None] = Field(default_factory=list, description="each run's wall seconds, in run order")


class ImportAssumption(BaseModel):
    field: str = Field(max_length=200, description="a config field")
    values: list[Any] = Field(default_factory=list, description="the values it had in this protocol's cells")


class ImportDocument(BaseModel):
    """One experiment of a report, as ``POST /experiments/import`` takes it (``report_documents`` makes it)."""

    model_config = {"extra": "forbid"}

    format: str = Field(default=IMPORT_FORMAT, max_length=64, description=IMPORT_FORMAT)
    report: str = Field(min_length=1, max_length=200, description="the report's folder name (tag report:<name>)")
    file: str = Field(max_length=200, description="the file it was read from, e.g. results.json")
    entry: str = Field(max_length=200, description="its key in that file (the protocol, or the ledger's name)")
    experiment_id: str | None = Field(default=None, max_length=64, description="its id in the service that computed it")
    generated_at: str | None = Field(default=None, max_length=64)
    git_commit: str | None = Field(default=None, max_length=64, description="the commit that computed it")
    spec: ExperimentSpec = Field(description="the spec the report states")
    created_at: str | None = Field(default=None, max_length=64)
    finished_at: str | None = Field(default=None, max_length=64)
    cells: list[ImportCell] = Field(default_factory=list, max_length=100_000)
    rows: list[SummaryRow] | None = Field(
        default=None,
        max_length=MAX_ROWS,
        description="a report's table rows: per cell (and group) each metric's per-run values, in run order",
    )
    runs: list[ImportRun] | None = Field(default=None, max_length=MAX_RUNS, description="or each run's metrics")
    run_seconds: list[ImportSeconds] = Field(default_factory=list, max_length=100_000)
    assumptions: list[ImportAssumption] = Field(
        default_factory=list, max_length=1000, description="the report's assumptions that name this protocol"
    )


class ImportedOut(BaseModel):
    id: str
    url: str = Field(description="GET this for the experiment")
    created: bool = Field(description="false: these numbers were imported before (nothing written)")
    name: str | None
    tags: list[str]


@dataclass
class Prepared:
    """An import document checked against this installation, ready for the store."""

    spec: Any  # ExperimentSpec (pins included)
    cells: int
    results: dict[tuple[int, int], RunResult]
    seconds: dict[tuple[int, int], float]
    key: str
    experiment_id: str | None
    name: str
    tags: list[str]
    notes: str
    created_at: datetime
    finished_at: datetime


# ------------------------------------------------------------------ reading a report folder


def _load(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except OSError as exc:
        raise ImportProblem("", f"cannot be read ({exc.strerror or exc})", str(path)) from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise ImportProblem("", f"not JSON ({exc})", str(path)) from None


def report_documents(folder: Path) -> list[ImportDocument]:
    """One ImportDocument per succeeded experiment of the report in ``folder`` (ImportProblem naming the file and
    the field otherwise). Experiments that did not succeed are left out (a report holds no failed run)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ImportProblem("", "not a folder (give a report's folder, e.g. reports/2026-12-24-faithful)", str(folder))
    if (folder / REPORT_FILE).is_file():
        return _reproduce_documents(folder, folder / REPORT_FILE)
    if (folder / LEDGER_FILE).is_file():
        return _ledger_documents(folder, folder / LEDGER_FILE)
    raise ImportProblem(
        "",
        f"not a report folder: it holds neither {REPORT_FILE} (motionlearn reproduce) nor "
        f"{LEDGER_FILE} (motionlearn ablate)",
        str(folder),
    )


def _field(doc: Any, key: str, kind: type | tuple[type, ...], where: str, file: str) -> Any:
    value = doc.get(key) if isinstance(doc, dict) else None
    if not isinstance(value, kind):
        names = " or ".join(k.__name__ for k in (kind if isinstance(kind, tuple) else (kind,)))
        raise ImportProblem(f"{where}{key}", f"missing or not a {names}", file)
    return value


def _loaded(path: Path, fmt: str) -> tuple[dict[str, Any], str]:
    """The document at ``path`` and its name, refused unless it is an object of format ``fmt``."""
    data, file = _load(path), str(path)
    if not isinstance(data, dict) or data.get("format") != fmt:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ImportProblem("format", f"{got!r}, not {fmt}", file)
    return data, file


def _reproduce_documents(folder: Path, path: Path) -> list[ImportDocument]:
    data, file = _loaded(path, REPORT_FORMAT)
    protocols = _field(data, "protocols", dict, "", file)
    environment = data.get("environment")
    env: dict[str, Any] = environment if isinstance(environment, dict) else {}
    assumptions = [a for a in data.get("assumptions") or [] if isinstance(a, dict) and a.get("field")]
    docs = []
    for name, doc in protocols.items():
        where = f"protocols.{name}."
        if not isinstance(doc, dict):
            raise ImportProblem(f"protocols.{name}", "not an object", file)
        if doc.get("status") != "succeeded":
            continue
        carried_from = doc.get("carried_from")
        carried: dict[str, Any] = carried_from if isinstance(carried_from, dict) else {}
        try:
            docs.append(
                ImportDocument(
                    report=folder.name,
                    file=path.name,
                    entry=name,
                    experiment_id=doc.get("experiment_id"),
                    generated_at=data.get("generated_at"),
                    git_commit=carried.get("git_commit") or env.get("git_commit"),
                    spec=_field(doc, "spec", dict, where, file),
                    created_at=doc.get("created_at"),
                    finished_at=doc.get("finished_at"),
                    cells=_field(doc, "cells", list, where, file),
                    rows=_field(doc, "rows", list, where, file),
                    run_seconds=doc.get("run_seconds") or [],
                    assumptions=cast(
                        list[ImportAssumption],  # dicts: pydantic validates them, naming the field
                        [
                            {"field": a["field"], "values": a.get("values") or []}
                            for a in assumptions
                            if name in (a.get("affects") or [])
                        ],
                    ),
                )
            )
        except ValidationError as exc:
            err = exc.errors()[0]
            raise ImportProblem(where + ".".join(map(str, err["loc"])), err["msg"], file) from None
    return docs


def _ledger_documents(folder: Path, path: Path) -> list[ImportDocument]:
    data, file = _loaded(path, LEDGER_FORMAT)
    docs = []
    for i, doc in enumerate(_field(data, "experiments", list, "", file)):
        where = f"experiments[{i}]."
        spec = _field(doc, "spec", dict, where, file)
        runs = _field(doc, "runs", list, where, file)
        try:
            docs.append(
                ImportDocument(
                    report=folder.name,
                    file=path.name,
                    entry=str(doc.get("name") or spec.get("name") or i),
                    experiment_id=doc.get("experiment_id"),
                    git_commit=doc.get("git_commit"),
                    spec=spec,
                    finished_at=doc.get("finished_at"),
                    cells=[],
                    runs=runs,
                )
            )
        except ValidationError as exc:
            err = exc.errors()[0]
            raise ImportProblem(where + ".".join(map(str, err["loc"])), err["msg"], file) from None
    return docs


# ------------------------------------------------------------------ checking and rebuilding


def _number(value: Any, field: str) -> float:
    """A metric value: a number, or null (the report's JSON for NaN and inf) as NaN."""
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ImportProblem(field, f"{value!r} is not a number")
    return float(value)


def _time(value: str | None, field: str, default: datetime) -> datetime:
    if not value:
        return default
    try:
        parsed = datetime.fromisoformat(value.replace("Z", "+00:00"))
        return (parsed if parsed.tzinfo else parsed.replace(tzinfo=timezone.utc)).astimezone(timezone.utc)
    except (ValueError, OverflowError):
        raise ImportProblem(field, f"{value!r} is not an ISO 8601 time") from None


def _pins(spec: Any, protocol: Any, assumptions: list[dict[str, Any]]) -> dict[str, Any]:
    """Fields whose value the report records for this protocol's cells (one value) and today's default differs."""
    cells = plan(spec)
    pins: dict[str, Any] = {}
    for i, a in enumerate(assumptions):
        field, values = a.get("field"), a.get("values")
        if not isinstance(field, str) or not isinstance(values, list) or len(values) != 1:
            continue
        if field in spec.set or field in spec.sweep or field in protocol.axes or not protocol.reads_path(field):
            continue
        try:
            today = [  # the cells whose learner has the field (an rbf cell has no network.init_range)
                jsonable(get_path(c.config, field))
                for c in cells
                if field not in other_learner_paths(c.config.network.learner)
            ]
        except (SpecError, KeyError, AttributeError, TypeError, ValueError):
            raise ImportProblem(f"assumptions[{i}].field", f"{field!r} is not a config field here") from None
        if any(v != values[0] for v in today):
            pins[field] = values[0]
    return pins


def _own_fields(params: dict[str, Any]) -> dict[str, Any]:
    """A report's cell parameters without the fields of another learner than the cell's: a report of before the
    network group's union (issue 26) could list one (nn-learners' rbf cells: the robot cell's ``network.hidden``),
    which that learner never read."""
    learner = params.get("network.learner", "gaussian-mlp")
    return {k: v for k, v in params.items() if k not in other_learner_paths(str(learner))}


def _results_from_rows(
    rows: list[dict[str, Any]], cells: int, runs: int, metrics: set[str], extra: set[str]
) -> dict[tuple[int, int], RunResult]:
    """Each run's result from a report's rows; ``extra`` gets the metrics the protocol's table has not here."""
    results = {(c, r): RunResult() for c in range(cells) for r in range(runs)}
    seen_cells, seen_groups = set(), set()
    for i, row in enumerate(rows):
        where = f"rows[{i}]"
        cell = row.get("cell") if isinstance(row, dict) else None
        if not isinstance(cell, int) or isinstance(cell, bool) or not 0 <= cell < cells:
            raise ImportProblem(f"{where}.cell", f"{cell!r} is not a cell of the plan (0 ... {cells - 1})")
        if row.get("runs") != runs:
            raise ImportProblem(
                f"{where}.runs",
                f"{row.get('runs')!r} runs, the spec has {runs}: a report of a "
                "succeeded experiment holds every run (which run a value is cannot be told)",
            )
        group = row.get("group")
        if group is not None and not isinstance(group, dict):
            raise ImportProblem(f"{where}.group", "neither null nor an object")
        ident = (cell, json.dumps(group, sort_keys=True))
        if ident in seen_groups:
            raise ImportProblem(f"{where}.group", f"a second row of cell {cell} for group {group}")
        seen_groups.add(ident)
        seen_cells.add(cell)
        row_metrics = row.get("metrics")
        if not isinstance(row_metrics, dict):
            raise ImportProblem(f"{where}.metrics", "missing or not an object")
        per_run: list[dict[str, float]] = [{} for _ in range(runs)]
        for name, s in row_metrics.items():
            field = f"{where}.metrics.{name}"
            if name not in metrics:
                extra.add(name)
            values = s.get("values") if isinstance(s, dict) else None
            if not isinstance(values, list) or len(values) != runs:
                raise ImportProblem(
                    f"{field}.values",
                    f"needs one value per run ({runs}), got {len(values) if isinstance(values, list) else 'none'}",
                )
            for r, v in enumerate(values):
                per_run[r][name] = _number(v, f"{field}.values[{r}]")
        for r in range(runs):
            result = results[(cell, r)]
            if group is None:
                result.metrics.update(per_run[r])
            else:
                result.groups.append({"key": group, "metrics": per_run[r]})
    missing = sorted(set(range(cells)) - seen_cells)
    if missing:
        raise ImportProblem("rows", f"no row for cell(s) {', '.join(map(str, missing))} of the plan")
    return results


def _results_from_runs(
    runs_: list[dict[str, Any]], cells: int, runs: int, metrics: set[str], extra: set[str]
) -> dict[tuple[int, int], RunResult]:
    """Each run's result from its own metrics; ``extra`` as in _results_from_rows."""
    results: dict[tuple[int, int], RunResult] = {}
    for i, run in enumerate(runs_):
        where = f"runs[{i}]"
        cell, index = (run.get("cell"), run.get("run")) if isinstance(run, dict) else (None, None)
        if not isinstance(cell, int) or not 0 <= cell < cells or not isinstance(index, int) or not 0 <= index < runs:
            raise ImportProblem(where, f"cell {cell!r}, run {index!r}: not a run of the plan ({cells} cells x {runs})")
        if (cell, index) in results:
            raise ImportProblem(where, f"a second result for cell {cell}, run {index}")
        values = run.get("metrics")
        if not isinstance(values, dict):
            raise ImportProblem(f"{where}.metrics", "missing or not an object")
        extra.update(name for name in values if name not in metrics)
        results[(cell, index)] = RunResult(metrics={k: _number(v, f"{where}.metrics.{k}") for k, v in values.items()})
    missing = cells * runs - len(results)
    if missing:
        raise ImportProblem("runs", f"{missing} of the plan's {cells * runs} runs have no result")
    return results


def digest(spec_data: dict[str, Any], results: dict[tuple[int, int], RunResult]) -> str:
    """sha256 of the stated spec and every run's numbers (NaN as null): the same numbers, the same key."""

    canonical = json.dumps(
        json_finite(
            {
                "spec": spec_data,
                "runs": [[c, r, results[(c, r)].metrics, results[(c, r)].groups] for c, r in sorted(results)],
            }
        ),
        sort_keys=True,
        separators=(",", ":"),
        allow_nan=False,
    )
    return hashlib.sha256(canonical.encode()).hexdigest()


def report_tag(report: str) -> str:
    """``report:<folder>`` within the tags' alphabet and 40 characters."""
    return "report:" + (re.sub(r"[^A-Za-z0-9_.:/+-]", "-", report)[:33] or "-")


def prepare(document: ImportDocument) -> Prepared:
    """Check a document against this installation's protocols and rebuild its runs (ImportProblem naming the field)."""
    if document.format != IMPORT_FORMAT:
        raise ImportProblem("format", f"{document.format!r}, not {IMPORT_FORMAT}")
    if (document.rows is None) == (document.runs is None):
        raise ImportProblem("rows", "give either rows (a report's table) or runs (each run's metrics)")
    stated = document.spec
    protocol = PROTOCOLS.get(stated.protocol)
    if protocol is None:
        raise ImportProblem(
            "spec.protocol",
            f"{stated.protocol!r} is not a protocol of this installation "
            f"(known: {', '.join(n for n in PROTOCOLS if not n.startswith('_'))})",
        )
    try:
        pins = _pins(stated, protocol, [a.model_dump() for a in document.assumptions])
        spec = stated.model_copy(update={"set": {**stated.set, **pins}}) if pins else stated
        cells = plan(spec)
    except SpecError as exc:
        raise ImportProblem(f"spec.{exc.path}", exc.message) from None
    if document.cells:
        ours = [c.overrides for c in cells]
        theirs = [_own_fields(c.params) for c in sorted(document.cells, key=lambda c: c.index)]
        if json.dumps(ours, sort_keys=True) != json.dumps(theirs, sort_keys=True):
            raise ImportProblem(
                "cells",
                f"the report's cells {theirs} are not the cells {stated.protocol} plans "
                f"here {ours}: its numbers would be shown under other parameters",
            )
    metrics, extra = set(protocol.metrics), set[str]()
    if document.rows is not None:
        results = _results_from_rows([r.model_dump() for r in document.rows], len(cells), spec.runs, metrics, extra)
    else:
        results = _results_from_runs(
            [r.model_dump() for r in document.runs or []], len(cells), spec.runs, metrics, extra
        )
    seconds: dict[tuple[int, int], float] = {}
    for c in document.run_seconds:
        if c.cell < len(cells) and len(c.values) == spec.runs:
            seconds.update({(c.cell, r): v for r, v in enumerate(c.values) if v is not None and math.isfinite(v)})
    recorded = [c.config_digest for c in sorted(document.cells, key=lambda c: c.index)]
    if recorded and None not in recorded:
        changed = [c.index for c, d in zip(cells, recorded) if config_digest(c.config) != d]
        config = (
            "the report recorded each cell's resolved configuration and the spec resolves to it here"
            if not changed
            else f"cell(s) {', '.join(map(str, changed))} resolve otherwise here than when "
            "computed (a default changed since): the numbers are those of the report's configuration"
        )
    else:
        config = (
            "the report did not record its cells' resolved configurations, so a default changed since "
            f"{(document.git_commit or 'it was computed')[:12]} beyond those set above cannot be told"
        )
    now = datetime.now(timezone.utc)
    finished = _time(document.finished_at, "finished_at", now)
    created = min(_time(document.created_at, "created_at", finished), finished)
    source = f"reports/{document.report}/{document.file}"
    lines = [
        f"Imported from {source} (entry {document.entry}"
        + (f", experiment {document.experiment_id} of the service that computed it" if document.experiment_id else "")
        + ")"
        + (f", generated {document.generated_at}" if document.generated_at else "")
        + (f", computed by commit {document.git_commit[:12]}" if document.git_commit else "")
        + ".",
        (
            "Its runs hold the report's per-run metrics only: no histories, records or weights (no per-run "
            "curves, no replay of its trained networks)."
        ),
    ]
    if pins:
        lines.append(
            "Set here from the report's assumptions table, where today's default differs: "
            + ", ".join(f"{k}={json.dumps(v)}" for k, v in pins.items())
            + "."
        )
    lines.append(f"Configuration: {config}.")
    if extra:
        lines.append(
            f"Metrics its runs hold that {spec.protocol}'s table does not show here (stored, not summarized): "
            + ", ".join(sorted(extra))
            + "."
        )
    name = printable(f"{stated.name or stated.protocol} [{document.report}]")[:200]
    return Prepared(
        spec=spec,
        cells=len(cells),
        results=results,
        seconds=seconds,
        key=KEY_PREFIX + digest(stated.model_dump(mode="json"), results),
        experiment_id=document.experiment_id,
        name=name,
        tags=[report_tag(document.report), IMPORTED_TAG],
        notes=printable("\n".join(lines), lines=True)[:5000],
        created_at=created,
        finished_at=finished,
    )
