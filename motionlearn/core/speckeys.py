"""The run config's dotted keys, for people: one line per key with its type, default and limits.

``motionlearn schema --keys`` prints :func:`key_lines`; the did-you-mean of the spec's and the
registry's "unknown ..." errors is ``motionlearn.core.text.did_you_mean``.
"""

from __future__ import annotations

import json
import types
import typing
from dataclasses import dataclass
from typing import Any, Iterable, Literal

from pydantic import BaseModel

from motionlearn.core.spec import RunConfig


@dataclass(frozen=True)
class Key:
    path: str
    type: str
    default: Any
    limits: str
    description: str


def _type_name(annotation: Any) -> str:
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is Literal:
        return "|".join(str(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        names = [_type_name(a) for a in args if a is not type(None)]
        return " | ".join(names) + (" | null" if type(None) in args else "")
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list[{_type_name(args[0])}]"
        return f"[{', '.join(_type_name(a) for a in args)}]"
    if origin is typing.Annotated:
        return _type_name(args[0])
    if isinstance(annotation, type):
        return {"float": "number", "int": "integer", "str": "text", "bool": "true|false"}.get(
            annotation.__name__, annotation.__name__)
    return str(annotation)


def _limits(field) -> str:
    words = []
    for meta in field.metadata:
        for attr, sign in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<"), ("min_length", "min length "),
                           ("max_length", "max length ")):
            value = getattr(meta, attr, None)
            if value is not None:
                words.append(f"{sign}{value:g}" if isinstance(value, float) else f"{sign}{value}")
    annotation = field.annotation
    for arg in typing.get_args(annotation) or (annotation,):
        if typing.get_origin(arg) is typing.Annotated:
            for meta in typing.get_args(arg)[1:]:
                for attr, sign in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
                    value = getattr(meta, attr, None)
                    if value is not None:
                        words.append(f"{sign}{value:g}")
    return " ".join(dict.fromkeys(words))


def _model_type(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    return None


def config_keys(model: type[BaseModel] = RunConfig, prefix: str = "", instance: BaseModel | None = None) -> list[Key]:
    """Every settable dotted key of the run config (groups expanded), with its default and limits."""
    instance = instance if instance is not None else model()
    keys: list[Key] = []
    for name, field in model.model_fields.items():
        path = f"{prefix}{name}"
        value = getattr(instance, name)
        sub = _model_type(field.annotation)
        if sub is not None and isinstance(value, BaseModel):
            keys.extend(config_keys(sub, f"{path}.", value))
            continue
        default = value.model_dump(mode="json") if isinstance(value, BaseModel) else value
        if isinstance(default, tuple):
            default = list(default)
        keys.append(Key(path, _type_name(field.annotation), default, _limits(field),
                        (field.description or "").split(";")[0].strip()))
    return keys


def key_lines(keys: Iterable[Key] | None = None) -> list[str]:
    """``robot.joints  integer = 3  [>=1 <=8]  number of revolute joints (and links)``, aligned."""
    keys = list(keys if keys is not None else config_keys())
    width = max(len(k.path) for k in keys)
    lines = []
    for k in keys:
        default = json.dumps(k.default, separators=(",", ":"))
        limits = f"  [{k.limits}]" if k.limits else ""
        about = f"  {k.description}" if k.description else ""
        lines.append(f"{k.path:<{width}}  {k.type} = {default}{limits}{about}")
    return lines
