"""Protocols declare the config groups they read (issue 26, item 2); what they ignore is derived.

- Every built-in protocol ignores exactly what it listed as ``ignores`` before ``reads`` existed (the lists
  below are those declarations, copied from commit 3c9883c), so the CLI's "never reads it" notes, the
  report's assumptions table and the dashboard's hidden groups are unchanged.
- A plug-in (``tests/study/payload_protocol.py``) adds a protocol that reads a new config group, with nothing
  outside that file edited: the group is validated, set, swept, planned, run and digested like a built-in one,
  and every other protocol ignores it.
- Digests of configs that exist today are unchanged (pinned from commit 3c9883c): the committed reports'
  ledgers and ``--carry`` match on them.
"""

from __future__ import annotations

import hashlib
import json
import sys

import pytest

from motionlearn.core.digest import config_digest, digest_data
from motionlearn.core.spec import CONFIG_GROUPS, ExperimentSpec, Frozen, RunConfig, register_group
from motionlearn.core.paths import SpecError, apply_overrides, get_path
from motionlearn.core.speckeys import config_keys, is_config_path
from motionlearn.study.experiment import execute_run, plan, plan_warnings
from motionlearn.study.plugins import load_plugins
from motionlearn.study.protocols.base import Protocol
from motionlearn.study.protocols.registry import PROTOCOLS

PLUGIN = "tests.study.payload_protocol"
HAEA_IGNORED = {"network", "training", "seeded", "controller_genes", "sequence", "sensors"}
NN_IGNORED = {"targets.count", "controller_genes", "sequence"}
IGNORED_BEFORE = {
    "step-response": {
        "network",
        "training",
        "seeded",
        "haea",
        "fitness",
        "targets",
        "controller_genes",
        "sequence",
        "sensors",
    },
    "pareto-front": {
        "network",
        "training",
        "seeded",
        "targets.count",
        "controller_genes",
        "sequence",
        "sensors",
        "haea.population",
        "haea.generations",
        "haea.f_min",
        "haea.mutation",
        "haea.rate_update",
    },
    "haea-convergence": HAEA_IGNORED,
    "haea-grid": HAEA_IGNORED,
    "haea-robots": HAEA_IGNORED,
    **{
        name: {"seeded", *NN_IGNORED}
        for name in ("nn-capacity", "nn-independent", "nn-dependent", "nn-growing", "nn-learners", "nn-pose")
    },
    **{name: NN_IGNORED for name in ("nn-seeded", "nn-adaptive", "nn-noisy", "nn-coherent")},
    "haea-controller": {"network", "training", "seeded", "sequence", "sensors"},
    "level2-sequence": {
        "network",
        "training",
        "seeded",
        "controller_genes",
        "sensors",
        "targets.count",
        "targets.sampler",
    },
    "level2-learned": {"seeded", "targets.count", "controller_genes"},
}


def built_in() -> dict[str, Protocol]:
    return {name: p for name, p in PROTOCOLS.items() if not name.startswith("_")}


def test_what_a_protocol_ignores_is_what_it_ignored_before():
    assert set(built_in()) == set(IGNORED_BEFORE)
    for name, protocol in built_in().items():
        ignored = {path for path in protocol.ignores if not path.startswith("extensions.")}
        assert ignored == IGNORED_BEFORE[name], name
        for path in (
            "robot.joints",
            "targets.count",
            "haea.bits",
            "network.hidden",
            "seeded.beta",
            "sequence.path",
            "sensors.r_sigma",
            "robot.plant.a1",
            "controller_genes",
        ):
            before = not any(path == p or path.startswith(p + ".") for p in IGNORED_BEFORE[name])
            assert protocol.reads_path(path) == before, (name, path)


def test_a_protocol_reading_an_unknown_group_is_refused():
    with pytest.raises(ValueError, match="'_x'.*reads 'haea.typo'"):
        Protocol(name="_x", description="", run=lambda ctx: None, metrics=(), reads=("haea", "haea.typo"))
    with pytest.raises(ValueError, match="'extensions.nowhere'"):
        Protocol(name="_x", description="", run=lambda ctx: None, metrics=(), reads=("extensions.nowhere",))
    assert Protocol(name="_x", description="", run=lambda ctx: None, metrics=()).ignores == ()
    assert is_config_path("robot.plant.a1") and not is_config_path("robot.plant.a9") and not is_config_path("x")


@pytest.fixture
def plugin():
    """The plug-in loaded for one test, then forgotten (its group would change ``schema --keys`` and every
    protocol's ``ignores`` for the tests after it in this process)."""
    load_plugins([PLUGIN])
    yield sys.modules[PLUGIN]
    CONFIG_GROUPS.pop("payload", None)
    del PROTOCOLS["_test-payload"]
    sys.modules.pop(PLUGIN, None)


def test_a_plugin_reads_a_new_config_group_through_plan_and_execute_run(plugin):
    payload = CONFIG_GROUPS["payload"]
    protocol = PROTOCOLS["_test-payload"]
    assert protocol.ignores[:2] == ("controller", "controller_genes") and "extensions.payload" not in protocol.ignores
    for name in built_in():  # every other protocol ignores the new group: a --set on it is said to change nothing
        assert "extensions.payload" in PROTOCOLS[name].ignores, name
    notes = plan_warnings(ExperimentSpec(protocol="haea-grid", set={"extensions.payload.mass": 2.0}, runs=1))
    assert notes == ["--set extensions.payload.mass: haea-grid never reads it, so it changes no number"]

    spec = ExperimentSpec(
        protocol="_test-payload", set={"extensions.payload.mass": 2.0}, sweep={"robot.joints": [2, 3]}, runs=1
    )
    assert plan_warnings(spec) == []
    cells = plan(spec)
    assert [c.config.group("payload").mass for c in cells] == [2.0, 2.0]
    results = [execute_run(spec, c.index, 0, cells=cells) for c in cells]
    # tau = m g (the lengths from the joint on), the 80-mu links of the default arm
    assert results[0].metrics == pytest.approx({"base_torque": 2.0 * 9.81 * 160, "last_torque": 2.0 * 9.81 * 80})
    assert results[1].metrics == pytest.approx({"base_torque": 2.0 * 9.81 * 240, "last_torque": 2.0 * 9.81 * 80})

    # the group in a config: dumped, parsed back (the store, a Ray task), keyed, read by path, digested
    config = cells[0].config
    data = config.model_dump(mode="json")
    assert data["extensions"] == {"payload": {"mass": 2.0, "gravity": 9.81}}
    assert RunConfig.model_validate(data) == config
    assert get_path(config, "extensions.payload.mass") == 2.0
    assert get_path(RunConfig(), "extensions.payload.gravity") == 9.81  # not set: the group's defaults
    assert {"extensions.payload.mass", "extensions.payload.gravity"} <= {k.path for k in config_keys()}
    from services.api.openapi import _leaf_schemas  # the service's document: set and sweep name its paths

    leaves = _leaf_schemas({})
    assert leaves["extensions.payload.mass"]["maximum"] == 100 and "extensions" not in leaves
    base = apply_overrides(RunConfig(), {"robot.joints": 2})
    assert config_digest(config) != config_digest(base)
    at_default = apply_overrides(base, {"extensions.payload.mass": 0.5})  # the default: as if never set
    assert at_default == base and "extensions" not in at_default.model_dump() and issubclass(payload, Frozen)

    # bad input names the field and the limit
    with pytest.raises(SpecError) as bad:
        plan(ExperimentSpec(protocol="_test-payload", set={"extensions.payload.mass": 1000}, runs=1))
    assert bad.value.path == "set.extensions.payload.mass" and "100" in bad.value.message
    with pytest.raises(SpecError, match="extensions.nothing"):
        apply_overrides(RunConfig(), {"extensions.nothing.x": 1})
    with pytest.raises(ValueError, match="extensions.nothing: unknown config group"):
        RunConfig.model_validate({"extensions": {"nothing": {}}})
    with pytest.raises(ValueError, match="registered already"):
        register_group("payload", type("Other", (Frozen,), {}))


def _flat_digest(cfg: RunConfig, network: dict, seeded: bool) -> str:
    """``config_digest`` of ``cfg`` with more fields in its flat network group (as a config of before the learners'
    union could hold them), by the digest's own rule (``digest_data``) and encoding."""
    data = cfg.model_dump(mode="json")
    data["network"] = {**data["network"], **network}
    text = json.dumps({"config": digest_data(data), "seeded": seeded}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def test_digests_of_todays_configs_are_unchanged():
    """Pinned from commit 3c9883c (before ``reads`` and plug-in groups): every built-in protocol's every cell."""
    assert config_digest(RunConfig()) == "08145bac0669844864d7ffef42fd6c68a7bc8ea28b5962b014b57fcf255e7bce"
    assert config_digest(RunConfig(), seeded=True) == "a20d24f3c75b64d5ec315d6352e6eeaf248be3b8802a995d54eb1688a7642c2b"
    lines = []
    for name in built_in():
        for cell in plan(ExperimentSpec(protocol=name, runs=1)):
            lines.append(f"{name} {cell.index} {config_digest(cell.config)} {config_digest(cell.config, seeded=True)}")
    assert len(lines) == 76
    # nn-coherent's coherent cells changed teacher on 2026-12-25 (neighbour-descent -> neighbour-ridge, chosen
    # by measurement: a change of that protocol, not of the digest rule): with those three cells set back to
    # neighbour-descent, the lines give the earlier pin
    before = []
    for name in built_in():
        for cell in plan(ExperimentSpec(protocol=name, runs=1)):
            cfg = cell.config
            if name == "nn-coherent" and cfg.training.teacher == "neighbour-ridge":
                cfg = apply_overrides(cfg, {"training.teacher": "neighbour-descent"})
            if name == "nn-learners" and cfg.network.learner == "rbf" and cfg.robot.joints == 2:
                # the rbf network has no network.hidden since issue 26's union (2026-12-25); this cell's held the
                # robot cell's [6, 6], unread: in the flat shape with it, the digest is the earlier one
                old = [_flat_digest(cfg, {"hidden": [6, 6]}, seeded) for seeded in (False, True)]
                before.append(f"{name} {cell.index} {old[0]} {old[1]}")
                continue
            before.append(f"{name} {cell.index} {config_digest(cfg)} {config_digest(cfg, seeded=True)}")
    assert (
        hashlib.sha256("\n".join(before).encode()).hexdigest()
        == "5d90b9e9c86b29d2b0b7ca8a450d7c3fd0f2c18fdac7770e1fda35448bdf5d5f"
    )
    assert (
        hashlib.sha256("\n".join(lines).encode()).hexdigest()
        == "a2e769a5bd9759cb0cf3f6a969d716d8a3bb35c0ac4c344503539156ea0cfca2"
    )
    pinned = {
        (("network.learner", "rbf"),): "8267da895b5b14b3246dfe9bf3741ae7a8e44f0c78a05851b75a376a936bde14",
        (
            ("training.stop", "threshold-converged"),
            ("training.stop_window", 20),
        ): "78f7414245d321f9d3714165bc56681868d3fab44c1ac780acd0d08f32ebf451",
        (("sensors.r_sigma", 2.0),): "4b4fd69e869c1f9d3f506d747fabb85d8d736ab9e7d481b925c43177792c2d65",
        (("network.preset", "neuroph-2.5"),): "59529d62723a12bd321515d8783352d9f3f39b0d10d356247b9c53ff3206b291",
    }
    for sets, digest in pinned.items():
        assert config_digest(apply_overrides(RunConfig(), dict(sets))) == digest, sets
