"""The base of every config model: ``Frozen`` (immutable, strict about unknown fields and JSON types), and the
value types the groups share. ``motionlearn.core.spec`` holds the groups, ``motionlearn.core.network`` the
network group's learners."""

from __future__ import annotations

from types import UnionType
from typing import Annotated, Any, Union, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator
from pydantic_core import PydanticCustomError


def scalar_problem(annotation: Any, value: Any) -> tuple[str, str] | None:
    """(error type, message) when ``value`` is a JSON boolean or string where ``annotation`` wants a number, or
    something else where it wants a boolean (recursing into tuples, lists and ``X | None``); else None. An
    integral float (``2.0``) stays an integer, as in JSON Schema; pydantic does the rest of the checking."""
    origin, args = get_origin(annotation), get_args(annotation)
    if origin is Annotated:
        return scalar_problem(args[0], value)
    if origin in (Union, UnionType):
        if value is None and type(None) in args:
            return None
        problems = [scalar_problem(a, value) for a in args if a is not type(None)]
        return problems[0] if problems and all(problems) else None
    if origin in (tuple, list) and isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            if origin is list or (len(args) == 2 and args[1] is Ellipsis):
                element = args[0] if args else None
            else:
                element = args[i] if i < len(args) else None
            problem = None if element is None else scalar_problem(element, item)
            if problem:
                return problem
        return None
    if annotation is bool and not isinstance(value, bool):
        return "bool_type", "Input should be a valid boolean (true or false)"
    if annotation in (int, float) and isinstance(value, (bool, str)):
        kind, what = ("int_type", "integer") if annotation is int else ("float_type", "number")
        return kind, f"Input should be a valid {what}, not a {'boolean' if isinstance(value, bool) else 'string'}"
    return None


class Frozen(BaseModel):
    """Immutable, strict about unknown fields (a typo is an error, never ignored) and about JSON types: a boolean
    or a string is no number (``"runs": true`` and ``"runs": "2"`` are refused), a number no boolean."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    @field_validator("*", mode="before")
    @classmethod
    def _json_types(cls, value: Any, info: ValidationInfo) -> Any:
        problem = scalar_problem(cls.model_fields[str(info.field_name)].annotation, value)
        if problem:
            raise PydanticCustomError(*problem)
        return value


PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
