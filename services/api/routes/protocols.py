"""Protocols: the named experiments a spec may start from, and the JSON Schemas of a spec."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, status

from motionlearn.core.glossary import describe
from motionlearn.study.protocols.registry import PROTOCOLS
from motionlearn.study.protocols.base import Protocol
from motionlearn.core.spec import ExperimentSpec, RunConfig
from motionlearn.core.text import short
from services.api.deps import require_read
from services.api.schemas import ErrorOut, MetricOut, ProtocolList, ProtocolOut, Schemas, finite

router = APIRouter(prefix="/protocols", tags=["protocols"], dependencies=[Depends(require_read)])


def protocol_out(protocol: Protocol) -> ProtocolOut:
    return ProtocolOut(
        name=protocol.name,
        description=protocol.description,
        metrics=list(protocol.metrics),
        metric_definitions=[MetricOut(**m) for m in describe(protocol.metrics)],
        defaults=finite(dict(protocol.defaults)),
        cells=[finite(dict(cell)) for cell in protocol.cells],
        axes=list(protocol.axes),
        group_label=protocol.group_label,
        deterministic=protocol.deterministic,
        config=protocol.base_config().model_dump(mode="json"),
        ignores=list(protocol.ignores),
        source_study=protocol.source_study,
    )


def schemas() -> Schemas:
    return Schemas(experiment_spec=ExperimentSpec.model_json_schema(), run_config=RunConfig.model_json_schema())


@router.get("", response_model=ProtocolList, summary="Protocols, with the spec's JSON Schemas")
def list_protocols() -> ProtocolList:
    return ProtocolList(protocols=[protocol_out(PROTOCOLS[name]) for name in sorted(PROTOCOLS)], schemas=schemas())


@router.get("/schema", response_model=Schemas, summary="JSON Schemas of ExperimentSpec and RunConfig")
def get_schemas() -> Schemas:
    return schemas()


@router.get("/{name}", response_model=ProtocolOut, responses={404: {"model": ErrorOut}}, summary="One protocol")
def get_protocol(name: str) -> ProtocolOut:
    if name not in PROTOCOLS:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, f"unknown protocol {short(name)!r}; known: {', '.join(sorted(PROTOCOLS))}"
        )
    return protocol_out(PROTOCOLS[name])
