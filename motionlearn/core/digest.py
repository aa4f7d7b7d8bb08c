"""The digest of a resolved run config, stable across versions that add fields (MODEL.md is silent; the project's
rule): what a report records to say "computed under exactly this configuration" (``--carry`` and the ledgers
match on it), and what a checkpoint of format 1 carries (``motionlearn.learning.checkpoints``).

The rule, frozen: the fields that existed at checkpoint format 1 (``FORMAT_1_FIELDS``) always count; any field
or group added since counts only off its default (a field's default is its earlier behaviour, the project's rule
for a new field), so a config that leaves the later ones at their defaults digests as it did before they
existed. A new field needs no edit here (the list of later fields this replaced grew with every one)."""

from __future__ import annotations

import hashlib
import json
from typing import Any

from motionlearn.core.spec import RBF_ONLY, MlpNetworkSpec, RbfNetworkSpec, RunConfig

__all__ = ["FORMAT_1_FIELDS", "READ_ONLY_WITH", "config_digest"]

FORMAT_1_FIELDS: dict[str, tuple[str, ...]] = {
    "robot": ("joints", "link_lengths", "joint_limit", "vision", "plant", "plants"),
    "controller": ("gain", "and_op", "accumulation"),
    "sim": ("t", "dt"),
    "targets": ("sampler", "tolerance", "count"),
    "fitness": ("alpha", "t_mmax"),
    "haea": ("population", "generations", "bits", "f_min", "mutation", "rate_update", "evaluation"),
    "network": (
        "hidden",
        "sigma",
        "structure",
        "dependent_inputs",
        "init_range",
        "learning_rate",
        "momentum",
        "update_order",
        "error_limit",
        "max_iterations",
        "error_measure",
        "trainer",
        "precision",
    ),
    "training": ("size", "queue_factor", "test_targets"),
    "seeded": ("D", "beta", "threshold_init", "seeding"),
}
"""The config's groups and fields at checkpoint format 1 (frozen: it never changes)."""
READ_ONLY_WITH = {
    "training.stop_window": ("training.stop", "fixed"),
    "training.stop_tolerance": ("training.stop", "fixed"),
    "training.teacher_tolerance": ("training.teacher", "haea"),
    "training.refine_population": ("training.teacher", "haea"),
    "training.refine_generations": ("training.teacher", "haea"),
    "training.coherence_weight": ("training.teacher", "haea"),
    "network.momentum_memory": ("network.momentum", 0.0),
}
"""Later fields read only when another is off a value (path -> (other path, its value)): with the other at
that value they are dropped from the digest whatever they hold."""


FLAT_NETWORK_DEFAULTS: dict[str, Any] = {
    **MlpNetworkSpec.model_validate({}).model_dump(mode="json"),
    **{name: RbfNetworkSpec.model_fields[name].default for name in RBF_ONLY},
}
"""The network group as one flat group of every learner's fields (its shape before the union of issue 26), at
its defaults: the digest reads a network in that shape, so a digest made before the union is made again."""


def flat_network(network: dict[str, Any]) -> dict[str, Any]:
    """A dumped network group of either learner in the flat shape: the fields its learner lacks at their
    defaults (an rbf network's gaussian-mlp fields, a gaussian-mlp's rbf ones), as a config of before the union
    dumped them."""
    return {**FLAT_NETWORK_DEFAULTS, **network}


def digest_data(data: dict[str, Any]) -> dict[str, Any]:
    """A dumped config (``model_dump(mode="json")``) as the digest reads it: a group added after format 1 only
    when off its defaults (then whole), a later field of a format-1 group only when off its default and read;
    the network group in its flat shape (``flat_network``)."""
    defaults = {**RunConfig().model_dump(mode="json"), "network": FLAT_NETWORK_DEFAULTS}
    if "network" in data:
        data = {**data, "network": flat_network(data["network"])}
    out: dict[str, Any] = {}
    for group, fields in data.items():
        if group not in FORMAT_1_FIELDS:  # a later group (sensors, sequence, a plug-in's extensions...)
            if fields != defaults.get(group, {}):
                out[group] = fields
            continue
        kept = {}
        for key, value in fields.items():
            if key not in FORMAT_1_FIELDS[group]:
                path = f"{group}.{key}"
                unread = path in READ_ONLY_WITH and _at(data, READ_ONLY_WITH[path][0]) == READ_ONLY_WITH[path][1]
                if value == defaults[group][key] or unread:
                    continue
            kept[key] = value
        out[group] = kept
    return out


def _at(data: dict[str, Any], path: str) -> Any:
    group, _, key = path.partition(".")
    return data[group][key]


def config_digest(cfg: RunConfig, seeded: bool = False) -> str:
    """The sha256 of a resolved run config as the project has read it since checkpoint format 1 (``digest_data``).
    Each cell of a report carries it (``--carry`` takes a protocol only if every cell's resolved config is the
    same, defaults included), and so does a checkpoint of format 1."""
    text = json.dumps({"config": digest_data(cfg.model_dump(mode="json")), "seeded": bool(seeded)}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()
