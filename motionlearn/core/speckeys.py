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

from motionlearn.core.spec import CONFIG_GROUPS, LEARNER_FIELDS, LEARNER_MODELS, RunConfig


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
    if origin is dict:
        return "object"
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
            annotation.__name__, annotation.__name__
        )
    return str(annotation)


def _limits(field) -> str:
    words = []
    for meta in field.metadata:
        for attr, sign in (
            ("ge", ">="),
            ("gt", ">"),
            ("le", "<="),
            ("lt", "<"),
            ("min_length", "min length "),
            ("max_length", "max length "),
        ):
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
        if model is RunConfig and name == "extensions" and CONFIG_GROUPS:  # the plug-in groups, each expanded
            for group, group_model in CONFIG_GROUPS.items():
                keys.extend(config_keys(group_model, f"{path}.{group}.", group_model()))
            continue
        if model is RunConfig and name == "network":  # the learners' union: common fields, then each one's own
            keys.extend(_network_keys(f"{path}."))
            continue
        value = getattr(instance, name)
        sub = _model_type(field.annotation)
        if sub is not None and isinstance(value, BaseModel):
            keys.extend(config_keys(sub, f"{path}.", value))
            continue
        default = value.model_dump(mode="json") if isinstance(value, BaseModel) else value
        if isinstance(default, tuple):
            default = list(default)
        keys.append(
            Key(
                path,
                _type_name(field.annotation),
                default,
                _limits(field),
                (field.description or "").split(";")[0].strip(),
            )
        )
    return keys


def _network_keys(prefix: str) -> list[Key]:
    """The network group's keys: the learner, the fields of every learner, then each learner's own (so named)."""
    out = [Key(f"{prefix}learner", "|".join(LEARNER_MODELS), "gaussian-mlp", "", "gaussian-mlp (the source) or rbf")]
    for learner, model in LEARNER_MODELS.items():
        for key in config_keys(model, prefix, model.model_validate({"learner": learner})):
            name = key.path.removeprefix(prefix)
            if name in LEARNER_FIELDS[learner]:
                text = key.description.removeprefix(f"{learner}: ")
                out.append(Key(key.path, key.type, key.default, key.limits, f"{learner} only: {text}".rstrip(": ")))
            elif name != "learner" and learner == "gaussian-mlp":
                out.append(key)
    return out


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


def _subgroups(model: type[BaseModel]) -> dict[str, type[BaseModel] | None]:
    """A model's fields: name -> the model of a group of fields, or None for a value."""
    out: dict[str, type[BaseModel] | None] = {}
    for name, info in model.model_fields.items():
        kind = info.annotation
        out[name] = kind if isinstance(kind, type) and issubclass(kind, BaseModel) else None
    return out


def _config_tree() -> dict[str, type[BaseModel] | None]:
    """RunConfig's groups, the plug-in groups as ``extensions.<name>``."""
    tree = {k: v for k, v in _subgroups(RunConfig).items() if k != "extensions"}
    tree.update({f"extensions.{name}": model for name, model in CONFIG_GROUPS.items()})
    return tree


def is_config_path(path: str) -> bool:
    """Whether ``path`` names a config group (``haea``, ``extensions.wind``) or a field in one."""
    tree: dict[str, type[BaseModel] | None] = _config_tree()
    rest = path
    while True:
        head = next((k for k in tree if rest == k or rest.startswith(k + ".")), None)
        if head is None:
            return False
        if rest == head:
            return True
        model = tree[head]
        if model is None:
            return False
        tree, rest = _subgroups(model), rest[len(head) + 1 :]


def unread_paths(reads: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The config groups and fields outside ``reads`` (groups or dotted fields): a group none of ``reads`` names
    or enters whole, else the unread fields of a partly read group (recursively), in RunConfig's order."""

    def unread(tree: dict[str, type[BaseModel] | None], prefix: str) -> list[str]:
        out: list[str] = []
        for key, model in tree.items():
            path = prefix + key
            if any(path == r or path.startswith(r + ".") for r in reads):
                continue
            if model is None or not any(r.startswith(path + ".") for r in reads):
                out.append(path)
            else:
                out.extend(unread(_subgroups(model), path + "."))
        return out

    return tuple(unread(_config_tree(), ""))
