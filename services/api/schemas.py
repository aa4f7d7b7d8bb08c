"""Response models of the API (what OpenAPI documents) and their construction from the store's records."""

from __future__ import annotations

import dataclasses
import math
from enum import StrEnum
from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, Field

from motionlearn.spec import ExperimentSpec
from motionlearn.text import control_error, printable
from services.store.abstract_store import STATUSES, ExperimentInfo, RunInfo, StoredResult

class Status(StrEnum):
    """The one status of experiments and runs (the store's STATUSES)."""

    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"


assert tuple(Status) == STATUSES, "Status must list the store's statuses"


def finite(value: Any) -> Any:
    """JSON has no NaN or infinity: non-finite floats become null, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value


# ------------------------------------------------------------------ experiments


class ExperimentCreated(BaseModel):
    id: str
    url: str = Field(description="GET this for status and progress")
    status: Status


class Progress(BaseModel):
    runs_total: int
    runs_done: int = Field(description="runs in a terminal state")
    runs_succeeded: int
    runs_failed: int
    runs_running: int
    runs_queued: int = Field(description="waiting, including runs backing off before a retry")
    runs_cancelled: int
    fraction: float = Field(description="runs_done / runs_total")
    running: dict[str, Any] = Field(
        default_factory=dict, description="progress within running runs, e.g. targets_done / targets_total"
    )


class ExperimentOut(BaseModel):
    id: str
    url: str
    name: str | None
    protocol: str
    status: Status
    progress: Progress
    spec: ExperimentSpec
    created_at: datetime
    updated_at: datetime
    finished_at: datetime | None
    version: int = Field(description="bumps on every change; the ETag")
    error: str | None = None


class ExperimentList(BaseModel):
    items: list[ExperimentOut]
    total: int
    limit: int
    offset: int


def _clean_spec(spec: ExperimentSpec) -> ExperimentSpec:
    """The spec with a name stored before control characters were refused shown escaped (the row is untouched)."""
    if spec.name is None or control_error(spec.name) is None:
        return spec
    return spec.model_copy(update={"name": printable(spec.name)})


def experiment_out(info: ExperimentInfo, url: str) -> ExperimentOut:
    total = info.runs_total
    spec = _clean_spec(info.spec)
    return ExperimentOut(
        id=info.id,
        url=url,
        name=spec.name,
        protocol=info.spec.protocol,
        status=info.status,
        progress=Progress(
            runs_total=total,
            runs_done=info.runs_done,
            runs_succeeded=info.runs_succeeded,
            runs_failed=info.runs_failed,
            runs_running=info.runs_running,
            runs_queued=info.runs_queued,
            runs_cancelled=info.runs_cancelled,
            fraction=info.runs_done / total if total else 1.0,
            running=finite(dict(info.progress or {})),
        ),
        spec=spec,
        created_at=info.created_at,
        updated_at=info.updated_at,
        finished_at=info.finished_at,
        version=info.version,
        error=info.error,
    )


# ------------------------------------------------------------------ runs


class RunOut(BaseModel):
    id: str
    url: str
    experiment_id: str
    cell_index: int
    run_index: int
    status: Status
    attempt: int
    max_attempts: int
    owner: str | None
    lease_expires_at: datetime | None
    started_at: datetime | None
    finished_at: datetime | None
    progress: dict[str, Any]
    error: str | None = Field(description="the last attempt's error (kept on a requeued run too)")
    wall_seconds: float | None
    cancel_requested: bool = Field(False, description="cancelled while a worker was running it")
    not_before: datetime | None = Field(None, description="queued: not claimed before this (retry back-off)")


class RunList(BaseModel):
    """One page of an experiment's runs, in (cell_index, run_index) order."""

    items: list[RunOut]
    limit: int
    next: str | None = Field(description="the URL of the next page (the same filters); null on the last page")
    next_cursor: str | None = Field(description="the cursor of the next page (c<cell>-r<run> of this page's last "
                                                "run); null on the last page")


class ArtifactOut(BaseModel):
    sha256: str
    format: str = Field(description="e.g. torch-state-dict for weights")
    url: str


class RunDetail(RunOut):
    metrics: dict[str, float | None] = Field(default_factory=dict)
    groups: list[dict[str, Any]] = Field(default_factory=list)
    histories: dict[str, list[float | None]] = Field(default_factory=dict)
    records: dict[str, list[dict[str, Any]]] = Field(default_factory=dict)
    artifacts: dict[str, ArtifactOut] = Field(default_factory=dict, description="name -> sha256 and download URL")


def run_fields(run: RunInfo, url: str) -> dict[str, Any]:
    """RunOut's fields from the store's RunInfo (JSON-safe numbers)."""
    return {**dataclasses.asdict(run), "url": url, "progress": finite(dict(run.progress or {})),
            "wall_seconds": finite(run.wall_seconds)}


def run_detail(run: RunInfo, url: str, stored: StoredResult | None, artifact_url) -> RunDetail:
    fields = run_fields(run, url)
    if stored is not None:
        data = finite(stored.result.to_json())
        fields.update(
            metrics=data["metrics"],
            groups=data["groups"],
            histories=data["histories"],
            records=data["records"],
            artifacts={
                name: ArtifactOut(sha256=digest, format=stored.artifact_formats.get(name, "bytes"),
                                  url=artifact_url(name))
                for name, digest in sorted(stored.artifact_digests.items())
            },
        )
    return RunDetail(**fields)


# ------------------------------------------------------------------ results


class MetricStat(BaseModel):
    mean: float | None = Field(description="mean over runs of the finite values (null if none)")
    std: float | None = Field(description="sample standard deviation (ddof=1; 0 for one run)")
    n: int = Field(description="number of finite values")
    values: list[float | None] = Field(description="one value per run, in run order")


class SummaryRow(BaseModel):
    cell: int
    label: str
    params: dict[str, Any]
    runs: int = Field(description="succeeded runs in this cell")
    group: dict[str, Any] | None = Field(description="per-group key (e.g. {'target': 3}) or null")
    metrics: dict[str, MetricStat]


class ExperimentResults(BaseModel):
    experiment_id: str
    status: Status
    complete: bool = Field(description="every run finished; otherwise the summary covers the succeeded runs so far")
    protocol: str
    runs: int
    seed: int
    metrics: list[str]
    rows: list[SummaryRow]


# ------------------------------------------------------------------ protocols


class MetricOut(BaseModel):
    """A metric's definition (``motionlearn.glossary``): what it measures, its unit, which way is better."""

    name: str
    label: str
    description: str
    unit: str = Field(description="mu (the source's length unit), deg, s, %, generations, samples, targets, "
                                  "epochs, points, or '' for none")
    better: Literal["higher", "lower"] | None = None


class ProtocolOut(BaseModel):
    name: str
    description: str
    metrics: list[str]
    metric_definitions: list[MetricOut] = Field(default_factory=list, description="each of `metrics` defined")
    defaults: dict[str, Any] = Field(description="overrides of RunConfig() that make the protocol's parameters")
    cells: list[dict[str, Any]] = Field(description="the protocol's own variations, one cell each")
    axes: list[str]
    group_label: str | None = None
    deterministic: bool = False
    config: dict[str, Any] = Field(description="the protocol's full base RunConfig")


class Schemas(BaseModel):
    experiment_spec: dict[str, Any] = Field(description="JSON Schema of the POST /experiments body")
    run_config: dict[str, Any] = Field(description="JSON Schema of RunConfig: the paths of set and sweep")


class ProtocolList(BaseModel):
    protocols: list[ProtocolOut]
    schemas: Schemas


# ------------------------------------------------------------------ health


class DatabaseHealth(BaseModel):
    ok: bool
    revision: str | None = None
    detail: str | None = None


class Health(BaseModel):
    status: Literal["ok", "unavailable"]
    database: DatabaseHealth
    queue: dict[str, int] = Field(default_factory=dict, description="runs of active experiments, by status")
    workers: int = Field(0, description="distinct owners of running runs")
    protocols: int


class ErrorOut(BaseModel):
    """Every error but a 422: what went wrong, in a sentence."""

    detail: str
