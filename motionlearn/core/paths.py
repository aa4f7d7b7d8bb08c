"""Field paths of a run config (``robot.joints``, ``haea.population``...): the keys of ``--set key=value`` and of
a sweep. ``apply_overrides`` sets them (validated again, errors naming the path: ``SpecError``), ``get_path``
reads one, the ``parse_*`` helpers read the CLI's texts, ``spec_document`` an experiment from a file and
``--set`` items. The models themselves are ``motionlearn.core.spec``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from motionlearn.core.spec import (
    CONFIG_GROUPS,
    LEARNER_FIELDS,
    LEARNER_MODELS,
    NETWORK_PRESETS,
    NetworkBase,
    RunConfig,
    config_loc,
)
from motionlearn.core.network import learner_of
from motionlearn.core.text import did_you_mean, short


class SpecError(ValueError):
    """A spec problem, with the dotted path of the field at fault."""

    def __init__(self, path: str, message: str):
        super().__init__(f"{path}: {message}")
        self.path = path
        self.message = message


def _as_dict(model: BaseModel) -> dict[str, Any]:
    return model.model_dump(mode="json")


def _leaf_paths(data: dict[str, Any], prefix: str = "") -> list[str]:
    """Every dotted key of a dumped config (what ``--set`` accepts), groups expanded."""
    out: list[str] = []
    for key, value in data.items():
        if isinstance(value, dict) and value and key not in ("plant",):
            out.extend(_leaf_paths(value, f"{prefix}{key}."))
        else:
            out.append(f"{prefix}{key}")
    return out


def apply_overrides(config: RunConfig, overrides: dict[str, Any]) -> RunConfig:
    """Return ``config`` with dotted-path overrides applied and re-validated.

    Raises SpecError naming the path for an unknown field or a value out of range.
    """
    if not overrides:
        return config
    data = _as_dict(config)
    learner = overrides.get("network.learner")
    if isinstance(learner, str) and learner in LEARNER_FIELDS and learner != data["network"]["learner"]:
        # another variant of the network group: the fields every learner has carried over, the rest its defaults
        common = {k: data["network"][k] for k in NetworkBase.model_fields}
        data["network"] = LEARNER_MODELS[learner].model_validate({**common, "learner": learner}).model_dump(mode="json")
    for path, value in sorted(overrides.items(), key=lambda item: item[0] != "network.learner"):
        node = data
        parts = path.split(".")
        if parts[0] == "extensions":  # a plug-in group: its defaults where the config has none of it
            groups = data.setdefault("extensions", {})
            if len(parts) > 1 and parts[1] in CONFIG_GROUPS and parts[1] not in groups:
                groups[parts[1]] = CONFIG_GROUPS[parts[1]]().model_dump(mode="json")
        for i, part in enumerate(parts):
            if not isinstance(node, dict) or part not in node:
                if i == 1 and parts[0] == "network" and isinstance(node, dict):
                    _foreign_field(path, part, node.get("learner"))
                hint = did_you_mean(path, _leaf_paths(data), "`motionlearn schema --keys`")
                raise SpecError(path, f"unknown field {short('.'.join(parts[: i + 1]))!r}{hint}")
            if i == len(parts) - 1:
                node[part] = value
            else:
                if node[part] is None:
                    raise SpecError(path, f"{'.'.join(parts[: i + 1])} is not a group of fields")
                node = node[part]
    preset = overrides.get("network.preset")
    if isinstance(preset, str) and preset in NETWORK_PRESETS:  # fills what these overrides leave (explicit wins)
        data["network"].update({k: v for k, v in NETWORK_PRESETS[preset].items() if f"network.{k}" not in overrides})
    try:
        return RunConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = config_loc(err["loc"])
        if err["type"] == "missing" and loc and loc[-1].isdigit():  # a tuple given too few items
            field = ".".join(loc[:-1])
            given = overrides.get(field, err.get("input"))
            raise SpecError(
                field, f"item {int(loc[-1]) + 1} is missing (too few items); got {json.dumps(given)}"
            ) from None
        path = ".".join(loc) or "config"
        msg = str(err["msg"]).removeprefix("Value error, ")
        head, sep, rest = msg.partition(": ")
        if sep and (head.startswith(f"{path}.") or path == "config") and " " not in head:  # a check naming its field
            path, msg = head, rest
        raise SpecError(path, msg) from None


def _foreign_field(path: str, name: str, learner: Any) -> None:
    """Raise the SpecError of ``network.<name>`` when it is a field of a learner other than the config's."""
    owner = learner_of(name)
    if owner is not None and owner != learner:
        own = ", ".join(LEARNER_FIELDS.get(str(learner), ())) or "none"
        raise SpecError(
            path,
            f"a field of the {owner} learner, and network.learner is {learner!r} (its own fields: {own}; "
            f"set network.learner = {owner!r} with it)",
        )


def get_path(config: BaseModel, path: str) -> Any:
    node: Any = config
    parts = path.split(".")
    if isinstance(config, RunConfig) and parts[0] == "extensions" and len(parts) > 1:
        node, parts = config.group(parts[1]), parts[2:]
    for part in parts:
        node = getattr(node, part)
    return node


def parse_set_value(raw: str) -> Any:
    """``--set key=value`` values are JSON where they parse (numbers, lists, null), else strings."""
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw


def parse_set_args(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise SpecError(item, "expected key=value")
        key, raw = item.split("=", 1)
        out[key.strip()] = parse_set_value(raw.strip())
    return out


def parse_sweep_args(items: list[str]) -> dict[str, list[Any]]:
    """``--sweep key=v1,v2,...``: the values as a JSON list where they parse (``[6,6],[8,8]``, ``2,3``),
    else split on commas, each value as in ``--set``."""
    out: dict[str, list[Any]] = {}
    for item in items:
        if "=" not in item:
            raise SpecError(f"--sweep {item}", "expected key=v1,v2,...")
        key, raw = (part.strip() for part in item.split("=", 1))
        try:
            values = json.loads(f"[{raw}]")
        except json.JSONDecodeError:
            values = [parse_set_value(v.strip()) for v in raw.split(",")]
        if not raw or not values:
            raise SpecError(f"--sweep {key}", "needs at least one value")
        out[key] = values
    return out


def spec_document(
    spec_or_protocol: str,
    *,
    runs: int | None = None,
    seed: int | None = None,
    sets: list[str] | tuple[str, ...] = (),
    name: str | None = None,
    sweeps: list[str] | tuple[str, ...] = (),
) -> dict[str, Any]:
    """The JSON body of an experiment from CLI pieces: a protocol name or a spec .json file, options on top.

    Not validated yet (the caller validates, or the server does); raises SpecError for an unreadable file or --set.
    """
    path = Path(spec_or_protocol)
    if spec_or_protocol.endswith(".json") or path.is_file():
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise SpecError(str(path), f"cannot read the spec: {exc}") from None
        if not isinstance(data, dict):
            raise SpecError(str(path), "must hold a JSON object (an experiment spec)")
    else:
        data = {"protocol": spec_or_protocol}
    try:
        overrides = parse_set_args(list(sets))
    except SpecError as exc:
        raise SpecError(f"--set {exc.path}", exc.message) from None
    if overrides:
        data["set"] = {**data.get("set", {}), **overrides}
    axes = parse_sweep_args(list(sweeps))
    if axes:
        data["sweep"] = {**data.get("sweep", {}), **axes}
    for key, value in (("runs", runs), ("seed", seed), ("name", name)):
        if value is not None:
            data[key] = value
    return data
