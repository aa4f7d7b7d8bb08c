"""The digest of a resolved run config, stable across versions that add fields (MODEL.md is silent; the project's
rule): what a checkpoint and a report record to say "computed under exactly this configuration"."""

from __future__ import annotations

import hashlib
import json

from motionlearn.core.spec import RunConfig

__all__ = ["LATER_FIELDS", "READ_ONLY_WITH", "config_digest"]

LATER_FIELDS = {
    "controller.speed_scale": 1.0, "controller_genes": None, "sensors": None, "sequence": None,
    "training.stop": "fixed", "training.stop_window": None, "training.stop_tolerance": None,
    "training.grow": None, "training.grow_after": None, "training.grow_max": None,
    "network.learner": None, "network.rbf_width": None, "network.rbf_ridge": None,
    "training.start": None, "network.pose_inputs": None,
    "training.teacher": None, "training.teacher_tolerance": None, "training.refine_population": None,
    "training.refine_generations": None, "training.coherence_weight": None, "robot.vision_scale": None,
    "network.init_rule": None, "network.output": None, "network.momentum_memory": None, "network.preset": None,
}
"""Config fields added after checkpoint format 1 (path -> the value that is the earlier behaviour; None: the
field's default): a config that leaves them there digests as it did before they existed, so a run
checkpointed by an earlier version resumes under this one."""
READ_ONLY_WITH = {"training.stop_window": ("training.stop", "fixed"),
                  "training.stop_tolerance": ("training.stop", "fixed"),
                  "training.teacher_tolerance": ("training.teacher", "haea"),
                  "training.refine_population": ("training.teacher", "haea"),
                  "training.refine_generations": ("training.teacher", "haea"),
                  "training.coherence_weight": ("training.teacher", "haea"),
                  "network.momentum_memory": ("network.momentum", 0.0)}
"""Later fields read only when another is off a value (path -> (other path, its value)): with the other at
that value they are dropped from the digest whatever they hold."""



def config_digest(cfg: RunConfig, seeded: bool = False) -> str:
    """The sha256 of a resolved run config as the project has read it since checkpoint format 1: the fields of
    ``LATER_FIELDS`` left at their earlier behaviour, and those of ``READ_ONLY_WITH`` that are not read, are
    dropped, so a config digests as it did before they existed. A training checkpoint carries it (a run
    resumes only under the config it was made with), and so does each cell of a report (``--carry`` takes a
    protocol only if every cell's resolved config is the same, defaults included)."""
    data, original = cfg.model_dump(mode="json"), cfg.model_dump(mode="json")
    defaults = RunConfig().model_dump(mode="json")

    def unread(path: str) -> bool:
        if path not in READ_ONLY_WITH:
            return False
        other, value = READ_ONLY_WITH[path]
        group, _, key = other.partition(".")
        return original[group][key] == value

    for path, earlier in LATER_FIELDS.items():
        group, _, key = path.partition(".")
        if not key:   # a whole group: dropped when every field is at its default
            if data.get(group) == defaults[group]:
                data.pop(group, None)
            continue
        value = data[group].get(key)
        at_default = value == (defaults[group][key] if earlier is None else earlier)
        if at_default or unread(path):
            data[group].pop(key, None)
    text = json.dumps({"config": data, "seeded": bool(seeded)}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()
