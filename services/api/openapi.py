"""The OpenAPI document, made to match what the server does (checked by schemathesis in tests/services/api/test_openapi.py).

FastAPI's generated document is the start; this module adds what only the server's configuration and
its shared handlers know:

- **security per operation**: ``bearer`` only on the operations that check the token with this
  server's settings (writes when ``MOTIONLEARN_API_TOKEN`` is set; reads too with
  ``MOTIONLEARN_PROTECT_READS``), an explicit ``security: []`` elsewhere, and a sentence in the
  description when no token is configured;
- **every status code** the shared parts answer, with its body: 401 (where the token is checked),
  404 (a path id: unknown, or not of the id's form), 413 (a body over the limit), 415 (a body not sent as
  JSON), 422 (our validation format: ``loc``, ``field``, ``msg``, ``type``, ``ctx``; on every operation, since
  a query parameter it does not declare is refused), 503 (the store is not open);
- **named, shared types**: the ``ProtocolName`` enum (the protocols registered when the document is
  built, plugins included) for the spec's ``protocol`` and ``/protocols/{name}``; inline free-form
  objects become named components (``FieldValues``, ``RunProgress``…), one per distinct shape;
- **the rules beyond JSON Schema**: each operation that checks one says so in its description and lists
  them in the extension ``x-motionlearn-rules`` (``RULES``: an id, the fields it relates, the rule in words);
  every other bound is JSON Schema's own (``maximum``, ``minItems``, ``uniqueItems``…);
- **parameters are never nullable** (an HTTP parameter is absent or a value; ``If-None-Match`` is a
  plain string).

The ``Status`` enum and the short operation ids (the route functions' names) come from the code
(services/api/schemas.py, ``create_app``).
"""

from __future__ import annotations

import copy
import json
from typing import Any

from fastapi import FastAPI, routing
from fastapi.openapi.utils import _get_api_route_for_openapi, get_openapi
from fastapi.routing import APIRoute

from motionlearn.study.protocols.registry import PROTOCOLS
from motionlearn.core.spec import CONFIG_GROUPS, LEARNER_FIELDS, RunConfig
from services.api import deps
from services.api.routes.compare import MAX_COMPARED
from services.api.search import MAX_CANDIDATES
from services.limits import CONFIG_LIMITS

BEARER = "bearer"
METHODS = ("get", "put", "post", "delete", "patch", "options", "head", "trace")

ERROR = {"$ref": "#/components/schemas/ErrorOut"}
PROBLEMS = {"$ref": "#/components/schemas/ValidationProblems"}

VALIDATION_SCHEMAS = {
    "ValidationProblem": {
        "title": "ValidationProblem",
        "type": "object",
        "required": ["loc", "field", "msg", "type"],
        "properties": {
            "loc": {
                "title": "Loc",
                "type": "array",
                "items": {"anyOf": [{"type": "string"}, {"type": "integer"}]},
                "description": "where: body, query, path or header, then the path inside it",
            },
            "field": {
                "title": "Field",
                "type": "string",
                "description": "the same as a dotted path, without the first part (e.g. set.haea.bits)",
            },
            "msg": {"title": "Msg", "type": "string", "description": "what is wrong, with the limit"},
            "type": {"title": "Type", "type": "string", "description": "e.g. int_type, limit_exceeded, spec_error"},
            "ctx": {
                "title": "Ctx",
                "type": "object",
                "additionalProperties": True,
                "description": 'the limit as data (e.g. {"ge": 1}), when there is one',
            },
        },
    },
    "ValidationProblems": {
        "title": "ValidationProblems",
        "type": "object",
        "required": ["detail"],
        "properties": {
            "detail": {"title": "Detail", "type": "array", "items": {"$ref": "#/components/schemas/ValidationProblem"}}
        },
    },
}

ENUM_NAMES = {
    ("TrajectoryRequest", "solver"): "TrajectorySolver",
    ("TrajectoryOut", "source"): "TrajectorySource",
    ("Health", "status"): "HealthStatus",
}
"""Inline enums of the models that become named components (query parameters of the same name share them)."""

INLINE_NAMES = {
    ("Progress", "running"): "RunProgress",
    ("RunOut", "progress"): "RunProgress",
    ("RunDetail", "progress"): "RunProgress",
    ("SummaryRow", "params"): "CellParams",
    ("ProtocolOut", "defaults"): "CellParams",
    ("SummaryRow", "group"): "GroupKey",
    ("CompareRow", "group"): "GroupKey",
    ("EstimateCell", "params"): "CellParams",
    ("EstimateProblem", "ctx"): "ProblemContext",
    ("ProtocolOut", "config"): "RunConfigValues",
    ("Schemas", "experiment_spec"): "JsonSchema",
    ("Schemas", "run_config"): "JsonSchema",
    ("Health", "queue"): "QueueCounts",
    ("ValidationProblem", "ctx"): "ProblemContext",
    ("RunDetail", "metrics"): "RunMetrics",
    ("RunDetail", "histories"): "RunHistories",
    ("RunDetail", "records"): "RunRecords",
    ("RunDetail", "artifacts"): "RunArtifacts",
    ("RunDetail", "groups"): "RunGroup",
    ("ProtocolOut", "cells"): "CellParams",
    ("SummaryRow", "metrics"): "CellMetrics",
    ("ImportCell", "params"): "CellParams",
    ("ImportRun", "metrics"): "RunMetrics",
    ("MatchedCell", "metrics"): "CellMetricMeans",
}
"""Names of the inline free-form objects that become components (the same name: one shared component)."""


RULES_EXTENSION = "x-motionlearn-rules"

_CELL_RULES = [
    {
        "id": "lengths-per-joint",
        "fields": ["robot.link_lengths", "robot.plants", "robot.joints"],
        "rule": "robot.link_lengths and robot.plants, when given, have robot.joints entries",
    },
    {
        "id": "whole-steps",
        "fields": ["sim.t", "sim.dt"],
        "rule": "sim.t is a whole number of sim.dt steps, at most 100000",
    },
    {
        "id": "rk4-stable",
        "fields": ["sim.dt", "robot.plant", "robot.plants"],
        "rule": "RK4 at sim.dt is stable for every plant: |1 + z + z^2/2 + z^3/6 + z^4/24| <= 1 for z = sim.dt * "
        "each root of s^2 + a1 s + a0 (docs/spec.md)",
    },
    {
        "id": "vision-covers-reach",
        "fields": ["robot.vision", "robot.link_lengths"],
        "rule": "robot.vision, when given, is at least the arm's reach (the sum of the link lengths)",
    },
    {
        "id": "workspace-drawable",
        "fields": ["targets.tolerance", "robot.joint_limit", "robot.link_lengths", "robot.joints", "targets.sampler"],
        "rule": "the workspace sampler can draw targets: the arm's reachable set grown by targets.tolerance covers "
        "at least 1e-3 of the disc of its reach (a fixed probe of 16384 candidates keeps 16; docs/api.md)",
    },
    {
        "id": "ordered-ranges",
        "fields": ["seeded.threshold_init", "controller_genes.gain_range", "controller_genes.speed_range"],
        "rule": "seeded.threshold_init has lo <= hi; the controller_genes ranges lo < hi",
    },
    {
        "id": "options-fit",
        "fields": [
            "network.learner",
            *(f"network.{name}" for own in LEARNER_FIELDS.values() for name in own),
            "training.grow",
            "network.pose_inputs",
            "training.start",
            "sequence.path",
            "sequence.points",
        ],
        "rule": "network.learner 'rbf' needs training.grow 'off'; network.pose_inputs needs training.start "
        "'random'; sequence.points is given exactly when sequence.path is 'list'; a network field of one learner "
        "(network.hidden: gaussian-mlp; network.rbf_width: rbf) is set on the cells of that learner, refused "
        "when no cell has it, and refused in a sweep beside cells of the other learner",
    },
    {
        "id": "protocol-check",
        "fields": ["protocol", "haea.bits", "training.stop", "controller_genes"],
        "rule": "each protocol's own check (GET /protocols/{name}): e.g. its axes, haea.bits within its table, "
        "controller genes proven stable",
    },
]
_LIMIT_RULE = {
    "id": "service-limits",
    "fields": ["", "protocol", "runs", "sweep", *(path for _, path in CONFIG_LIMITS)],
    "rule": "the grid's size and the worst-case cost estimate stay under this server's limits "
    "(POST /experiments/estimate reports them; each a 422 of type limit_exceeded naming the "
    "MOTIONLEARN_ setting; field '' for the whole experiment's cost)",
}
_RUN_RULE = {
    "id": "fits-the-run",
    "fields": ["commands", "start_deg", "target"],
    "rule": "commands and start_deg have one entry per joint of the run's arm, each command within "
    "+-robot.joint_limit; target within the run's vision distance",
}
RULES: dict[str, list[dict[str, Any]]] = {
    "create_experiment": [*_CELL_RULES, _LIMIT_RULE],
    "estimate_experiment": _CELL_RULES,
    "post_trajectory": [_RUN_RULE],
    "get_trajectory": [
        _RUN_RULE,
        {
            "id": "random-alone",
            "fields": ["random", "target", "commands"],
            "rule": "random=true draws the target: without target and commands (the POST "
            "body's schema states it; query parameters cannot)",
        },
    ],
    "list_experiments": [
        {
            "id": "cursor-of-this-list",
            "fields": ["cursor", "offset"],
            "rule": "cursor is a next_cursor this list gave for the same sort and order (opaque), and "
            "comes without an offset",
        },
        {
            "id": "filter-language",
            "fields": ["filter", "sort"],
            "rule": "filter is terms of the filter language joined by and (docs/api.md: field, "
            "comparator, value), naming run-config keys and metrics that exist here; sort's "
            "metrics.<name> is a metric a registered protocol reports; a filter on params or "
            f"metrics compares at most {MAX_CANDIDATES} experiments its other terms match",
        },
    ],
    "import_experiment": [
        {
            "id": "this-installation",
            "fields": ["format", "spec", "cells", "rows", "runs", "assumptions", "experiment_id"],
            "rule": "the report's protocol is registered here, its cells are the ones the protocol "
            "plans here, each row has one value per run; the spec's grid and runs stay "
            "under this server's limits (each a 422 naming spec.<field>)",
        }
    ],
    "get_across": [
        {
            "id": "columns-of-these-runs",
            "fields": ["x", "metric"],
            "rule": "x is a column of these experiments' runs in long form (param.<path>, protocol, seed, "
            "label) and metric a metric one of their runs reports",
        }
    ],
}
"""The rules an operation checks beyond its JSON Schema: schema-valid input breaking one is a 422 naming the
field (tests/services/api/openapi/schemathesis_hooks.py holds the server to exactly these)."""


def _state_rules(op: dict[str, Any]) -> None:
    rules = RULES.get(op.get("operationId", ""))
    if not rules:
        return
    op[RULES_EXTENSION] = copy.deepcopy(rules)
    listed = "; ".join(f"**{r['id']}**: {r['rule']}" for r in rules)
    op["description"] = (
        f"{op.get('description') or ''}\n\nRules beyond the JSON Schema (also in "
        f"`{RULES_EXTENSION}`), each a 422 naming the field: {listed}."
    ).strip()


IDS_PARAMS = {"/compare": 2, "/export.csv": 1, "/across": 1}
"""The operations whose ``ids`` is a comma-separated list of experiment ids, and its fewest."""


def _ids_array(param: dict[str, Any], fewest: int) -> None:
    """``ids`` (IDS_PARAMS): a comma-separated list, as OpenAPI says it (form style, not exploded), so that
    ``uniqueItems`` states the one rule its pattern could not."""
    param["schema"] = {
        "type": "array",
        "minItems": fewest,
        "maxItems": MAX_COMPARED,
        "uniqueItems": True,
        "items": {"type": "string", "pattern": "^[0-9a-f]{12}$"},
    }
    param["style"], param["explode"] = "form", False


def api_routes(app: FastAPI) -> list[APIRoute]:
    """The app's operations as FastAPI routes them (prefixes and routers' dependencies included)."""
    routes = (_get_api_route_for_openapi(ctx) for ctx in routing.iter_route_contexts(app.routes))
    return [route for route in routes if route is not None]


def _calls(dependant: Any) -> set[Any]:
    out = {dependant.call}
    for sub in dependant.dependencies:
        out |= _calls(sub)
    return out


def access(route: APIRoute, settings: Any) -> tuple[bool, bool]:
    """(checks the token with these settings, uses the store) for one route."""
    calls = _calls(route.dependant)
    token = bool(settings.api_token) and (
        deps.require_write in calls or (deps.require_read in calls and settings.protect_reads)
    )
    return token, deps.get_store in calls


def _strip_null(schema: dict[str, Any]) -> dict[str, Any]:
    options = schema.get("anyOf")
    if options and any(o == {"type": "null"} for o in options):
        rest = [o for o in options if o != {"type": "null"}]
        schema = {k: v for k, v in schema.items() if k != "anyOf"}
        if len(rest) == 1:
            schema = {**rest[0], **schema}
        else:
            schema["anyOf"] = rest
        if schema.get("default", 0) is None:
            del schema["default"]
    return schema


def _shape(schema: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in schema.items() if k not in ("title", "description", "default")}


def _hoist(components: dict[str, Any]) -> None:
    """Inline free-form objects (``additionalProperties``) of the components' properties as named components."""
    for (model, prop), name in INLINE_NAMES.items():
        props = components.get(model, {}).get("properties", {})
        if prop not in props:
            continue
        schema = props[prop]
        nullable = False
        if "anyOf" in schema:
            options = [o for o in schema["anyOf"] if o != {"type": "null"}]
            nullable = len(options) < len(schema["anyOf"])
            if len(options) != 1:
                continue
            inner = options[0]
        else:
            inner = schema
        items = inner.get("type") == "array" and isinstance(inner.get("items"), dict)
        if items:  # a list of free-form objects: its items are the component
            schema, inner, nullable = inner, inner["items"], False
        if inner.get("type") != "object" or "$ref" in inner:
            continue
        shared = {**_shape(inner), "title": name}
        if name in components and _shape(components[name]) != _shape(shared):
            raise ValueError(f"two shapes for the component {name}: {components[name]} and {shared}")
        components.setdefault(name, shared)
        ref = {"$ref": f"#/components/schemas/{name}"}
        keep = {k: v for k, v in schema.items() if k in ("description", "default") and not (k == "default" and v)}
        if items:
            props[prop] = {**{k: v for k, v in schema.items() if k != "items"}, "items": ref}
        else:
            props[prop] = {"anyOf": [ref, {"type": "null"}], **keep} if nullable else {**ref, **keep}
    for (model, prop), name in ENUM_NAMES.items():
        props = components.get(model, {}).get("properties", {})
        if prop in props and "enum" in props[prop]:
            enum = props[prop]
            components[name] = {"title": name, "type": enum.get("type", "string"), "enum": enum["enum"]}
            props[prop] = {
                "$ref": f"#/components/schemas/{name}",
                **{k: v for k, v in enum.items() if k in ("description", "default")},
            }


def _leaf_schemas(components: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Every settable RunConfig path (``robot.joints``…) with the JSON Schema of its value; the models it refers
    to are added to ``components``."""
    schema = RunConfig.model_json_schema(ref_template="#/components/schemas/{model}")
    defs = schema.pop("$defs", {})
    out: dict[str, dict[str, Any]] = {}

    def walk(node: dict[str, Any], prefix: str) -> None:
        for name, prop in node.get("properties", {}).items():
            ref = prop.get("$ref", "")
            model = ref.rsplit("/", 1)[-1] if ref else None
            if model and prefix == "" and model in defs:  # a group of fields (robot, haea…): its leaves
                walk(defs[model], f"{name}.")
                continue
            variants = [o["$ref"].rsplit("/", 1)[-1] for o in prop.get("oneOf", []) if "$ref" in o]
            if prefix == "" and variants and all(v in defs for v in variants):  # the network group's learners
                for variant in variants:
                    walk(defs[variant], f"{name}.")
                learner = [defs[d]["properties"]["learner"]["const"] for d in variants]
                out[f"{name}.learner"] = {
                    "type": "string",
                    "enum": learner,
                    "description": "the learner (its own fields)",
                }
                continue
            if prefix == "" and name == "extensions":  # the plug-in groups registered here, each expanded
                for group, group_model in CONFIG_GROUPS.items():
                    group_schema = group_model.model_json_schema(ref_template="#/components/schemas/{model}")
                    defs.update(group_schema.pop("$defs", {}))
                    walk(group_schema, f"extensions.{group}.")
                continue
            out[f"{prefix}{name}"] = {k: v for k, v in prop.items() if k not in ("title", "default")}

    walk(schema, "")
    for path, leaf in out.items():  # a leaf's enum: one named component, shared by set and sweep
        if "enum" in leaf:
            name = "".join(part[:1].upper() + part[1:] for part in path.replace("_", ".").split("."))
            components[name] = {"title": name, "type": leaf.get("type", "string"), "enum": leaf["enum"]}
            out[path] = {
                "$ref": f"#/components/schemas/{name}",
                **({"description": leaf["description"]} if "description" in leaf else {}),
            }
    used = json.dumps(out)
    for name, definition in defs.items():
        if f'/{name}"' in used:
            components.setdefault(name, definition)
    return out


def _service_limits(leaves: dict[str, dict[str, Any]], settings: Any) -> None:
    """The service's own bounds (MOTIONLEARN_MAX_JOINTS…) where they are tighter than the spec's."""
    for setting, path in CONFIG_LIMITS:
        limit = getattr(settings, setting, None)
        if path in leaves and limit and limit > 0:
            leaves[path]["maximum"] = min(leaves[path].get("maximum", limit), limit)


def _spec_fields(components: dict[str, Any], settings: Any) -> None:
    """``set`` and ``sweep`` of ExperimentSpec as what they are: the RunConfig paths, each with its value's
    schema (a sweep: a non-empty list of such values); no other key."""
    leaves = _leaf_schemas(components)
    _service_limits(leaves, settings)
    props = components["ExperimentSpec"]["properties"]
    props["set"] = {"$ref": "#/components/schemas/FieldValues"}
    props["sweep"] = {"$ref": "#/components/schemas/FieldSweep"}
    components["FieldValues"] = {
        "title": "FieldValues",
        "type": "object",
        "additionalProperties": False,
        "properties": leaves,
        "description": "RunConfig field path -> value (GET /protocols/schema: run_config)",
    }
    components["FieldSweep"] = {
        "title": "FieldSweep",
        "type": "object",
        "additionalProperties": False,
        "properties": {
            path: {"type": "array", "minItems": 1, "uniqueItems": True, "items": leaf} for path, leaf in leaves.items()
        },
        "description": "RunConfig field path -> the values of a grid axis",
    }


def build(app: FastAPI, settings: Any) -> dict[str, Any]:
    doc = get_openapi(
        title=app.title,
        version=app.version,
        summary=app.summary,
        description=app.description,
        routes=app.routes,
        separate_input_output_schemas=False,
    )
    doc = copy.deepcopy(doc)
    components = doc.setdefault("components", {}).setdefault("schemas", {})
    components.pop("HTTPValidationError", None)
    components.pop("ValidationError", None)
    components.update(copy.deepcopy(VALIDATION_SCHEMAS))
    components["ProtocolName"] = {
        "title": "ProtocolName",
        "type": "string",
        "enum": sorted(PROTOCOLS),
        "description": "a protocol registered on this server (GET /protocols)",
    }
    for model, prop in (("ExperimentSpec", "protocol"), ("ProtocolOut", "name")):
        if prop in components.get(model, {}).get("properties", {}):
            components[model]["properties"][prop] = {"$ref": "#/components/schemas/ProtocolName"}
    _spec_fields(components, settings)
    _hoist(components)

    any_token = False
    routes = {(route.path_format, method.lower()): route for route in api_routes(app) for method in route.methods}
    for path, operations in doc.get("paths", {}).items():
        for method, op in operations.items():
            if method not in METHODS:
                continue
            route = routes[(path, method)]
            token, store = access(route, settings)
            any_token |= token
            params = op.get("parameters", [])
            for param in params:
                param["schema"] = _strip_null(param.get("schema", {}))
                if param["in"] == "path" and param["name"] == "name" and path.startswith("/protocols"):
                    param["schema"] = {"$ref": "#/components/schemas/ProtocolName"}
                if param["name"] == "solver" and "enum" in param["schema"]:
                    param["schema"] = {
                        "$ref": "#/components/schemas/TrajectorySolver",
                        **{k: v for k, v in param["schema"].items() if k == "default"},
                    }
                if param["name"] == "ids" and path in IDS_PARAMS:
                    _ids_array(param, IDS_PARAMS[path])
                if param["name"] == "wait" and "maximum" in param["schema"]:
                    param["schema"]["maximum"] = min(param["schema"]["maximum"], settings.max_wait_seconds)
            _state_rules(op)
            responses = op.setdefault("responses", {})
            op["security"] = [{BEARER: []}] if token else []
            if token:
                responses["401"] = {
                    "description": "no valid 'Authorization: Bearer <token>' header",
                    "headers": {"WWW-Authenticate": {"schema": {"type": "string"}, "description": "Bearer"}},
                    "content": {"application/json": {"schema": ERROR}},
                }
            if any(p["in"] == "path" for p in params):
                found = responses.get("404", {})
                responses["404"] = {
                    "description": found.get("description", "unknown id, or not of the id's form"),
                    "content": {"application/json": {"schema": ERROR}},
                }
            if "requestBody" in op:
                responses["413"] = {
                    "description": f"the body exceeds {settings.max_body_bytes} bytes",
                    "content": {"application/json": {"schema": ERROR}},
                }
                responses["415"] = {
                    "description": "the body is not declared 'Content-Type: application/json' "
                    "(or a +json type); the detail says what to send",
                    "content": {"application/json": {"schema": ERROR}},
                }
            # every operation: a query parameter it does not declare is a 422 too (deps.known_query)
            description = responses.get("422", {}).get("description", "Validation Error")
            if description == "Validation Error":
                inputs = "requestBody" in op or any(p["in"] in ("query", "header") for p in params)
                description = (
                    "invalid input: each problem's loc / field names it, msg states the limit" if inputs else ""
                )
            description = (
                f"{description}; so is a query parameter the operation does not take"
                if description
                else "a query parameter the operation does not take (loc / field names each one)"
            )
            responses["422"] = {"description": description, "content": {"application/json": {"schema": PROBLEMS}}}
            if store and "503" not in responses:
                responses["503"] = {
                    "description": "the database is not open (the server is starting or stopping)",
                    "content": {"application/json": {"schema": ERROR}},
                }
            for response in responses.values():
                for media in response.get("content", {}).values():
                    if media.get("schema") == {}:
                        del media["schema"]
    if any_token:
        doc["components"]["securitySchemes"] = {
            BEARER: {
                "type": "http",
                "scheme": "bearer",
                "description": "MOTIONLEARN_API_TOKEN of the server: 'Authorization: Bearer <token>'",
            }
        }
    access_text = (
        "Authentication: operations whose `security` names `bearer` need `Authorization: Bearer <token>` "
        "(the server's MOTIONLEARN_API_TOKEN); the others need nothing."
        if any_token
        else "Authentication: this server has no API token configured (MOTIONLEARN_API_TOKEN), so no operation "
        "requires authentication."
    )
    doc["info"]["description"] = f"{doc['info'].get('description') or ''}\n\n{access_text}".strip()
    return doc


def install(app: FastAPI, settings: Any) -> None:
    """``app.openapi()`` returns :func:`build`'s document (made once, on first use)."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = build(app, settings)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
