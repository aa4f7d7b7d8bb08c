"""A check of our own for schemathesis (tests/services/api/test_openapi.py loads it with SCHEMATHESIS_HOOKS).

Some rules of the API cannot be written in JSON Schema: a spec's cells must plan (sim.t a whole number
of steps of sim.dt, robot.link_lengths as many as robot.joints, a value on a protocol's own axis), its
worst-case cost must stay under the service's limits, and a trajectory's commands must fit the run's arm.
For the operations that list such rules in the document (``x-motionlearn-rules``, services/api/openapi.py),
schemathesis.toml lets ``positive_data_acceptance`` take a 422; this check makes sure such a 422 names a field
of a listed rule and is never a rule the schema could have stated (a type, a range, a pattern, a missing or
unknown field): the document must say every one of those.
"""

from __future__ import annotations

import schemathesis

RULES = "x-motionlearn-rules"

SCHEMA_LEVEL = {
    "missing",
    "extra_forbidden",
    "literal_error",
    "enum",
    "greater_than",
    "greater_than_equal",
    "less_than",
    "less_than_equal",
    "multiple_of",
    "too_short",
    "too_long",
    "string_too_short",
    "string_too_long",
    "string_pattern_mismatch",
    "json_invalid",
    "union_tag_invalid",
    "finite_number",
    "int_from_float",
}
"""pydantic's error types for what a JSON Schema says (besides every ``*_type`` and ``*_parsing``)."""


def schema_level(kind: str) -> bool:
    return kind in SCHEMA_LEVEL or kind.endswith(("_type", "_parsing"))


@schemathesis.check
def rejections_beyond_the_schema_only(ctx, response, case):
    """A schema-valid request refused with 422 is refused for a rule JSON Schema cannot state."""
    meta = case.meta
    if meta is None or not meta.generation.mode.is_positive or response.status_code != 422:
        return None
    problems = response.json().get("detail", [])
    stated = [p for p in problems if schema_level(str(p.get("type", "")))]
    if stated:
        raise AssertionError(f"a schema-valid request was refused for a rule the schema should state: {stated[:3]}")
    rules = case.operation.definition.raw.get(RULES, [])
    fields = {field for rule in rules for field in rule["fields"]}
    unlisted = [p for p in problems if not listed(str(p.get("field", "")), fields)]
    if unlisted:
        raise AssertionError(f"a schema-valid request was refused for a rule {RULES} does not list: {unlisted[:3]}")
    return None


def listed(field: str, fields: set[str]) -> bool:
    """Whether a 422's field (``sweep.sequence.points``, ``start_deg.1``, ``haea.bits``) is a field of a listed
    rule, inside one or a group of one (``set.`` and ``sweep.`` prefix the config's fields)."""
    if field in fields:
        return True
    parts = field.split(".")
    bare = ".".join(parts[1:]) if parts[0] in ("set", "sweep") and len(parts) > 1 else field
    return any(f and (bare == f or bare.startswith(f"{f}.") or f.startswith(f"{bare}.")) for f in fields)
