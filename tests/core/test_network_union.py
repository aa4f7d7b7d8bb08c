"""The network group as a discriminated union of learners (issue 26): each variant with only its own fields, the
paths unchanged, the digests of before the union made again, earlier checkpoints read, the schema as strict as
the server."""

from __future__ import annotations

import io
import json

import jsonschema
import numpy as np
import pytest
from pydantic import ValidationError

from motionlearn.core.digest import config_digest
from motionlearn.core.paths import SpecError, apply_overrides
from motionlearn.core.spec import (
    LEARNER_FIELDS,
    MlpNetworkSpec,
    RbfNetworkSpec,
    RunConfig,
    ExperimentSpec,
    config_loc,
)
from motionlearn.core.speckeys import config_keys
from motionlearn.learning import checkpoints
from motionlearn.learning.training import run_training
from motionlearn.study.experiment import plan, plan_warnings

RBF = {"network.learner": "rbf"}
TINY = {
    "robot.joints": 2,
    "training.size": 4,
    "training.test_targets": 5,
    "haea.generations": 6,
    "haea.population": 8,
    "haea.bits": 4,
}


def test_each_learner_has_its_own_fields_and_the_common_ones():
    mlp, rbf = RunConfig().network, apply_overrides(RunConfig(), RBF).network
    assert isinstance(mlp, MlpNetworkSpec) and isinstance(rbf, RbfNetworkSpec)
    common = {"learner", "structure", "error_limit", "pose_inputs"}
    assert set(RbfNetworkSpec.model_fields) == common | {"rbf_width", "rbf_ridge"}
    assert set(MlpNetworkSpec.model_fields) == common | set(LEARNER_FIELDS["gaussian-mlp"])
    assert not set(LEARNER_FIELDS["gaussian-mlp"]) & set(LEARNER_FIELDS["rbf"])
    assert "hidden" in LEARNER_FIELDS["gaussian-mlp"] and "rbf_width" not in MlpNetworkSpec.model_fields
    # a dump reads back as the same variant (a missing learner is the default)
    for cfg in (RunConfig(), apply_overrides(RunConfig(), {**RBF, "network.rbf_width": 0.5})):
        assert RunConfig.model_validate(cfg.model_dump(mode="json")) == cfg
    assert RunConfig.model_validate({"network": {"hidden": [3, 4]}}).network.hidden == (3, 4)


@pytest.mark.parametrize(
    "overrides, path, words",
    [
        ({**RBF, "network.hidden": [6, 6]}, "network.hidden", "a field of the gaussian-mlp learner"),
        ({"network.rbf_width": 0.4}, "network.rbf_width", "a field of the rbf learner"),
        ({**RBF, "network.preset": "neuroph-2.5"}, "network.preset", "network.learner is 'rbf'"),
        ({"network.learner": "svm"}, "network.learner", "'gaussian-mlp' or 'rbf'"),
        ({"network.learner": 3}, "network.learner", "'gaussian-mlp' or 'rbf'"),
        ({**RBF, "network.rbf_width": -1}, "network.rbf_width", "greater than 0"),
        ({**RBF, "training.grow": "failures"}, "training.grow", "rbf learner"),
    ],
)
def test_a_field_of_another_learner_is_an_error_naming_it(overrides, path, words):
    with pytest.raises(SpecError) as bad:
        apply_overrides(RunConfig(), overrides)
    assert bad.value.path == path and words in bad.value.message


def test_validation_errors_name_the_field_without_the_variant():
    with pytest.raises(ValidationError) as bad:
        RunConfig.model_validate({"network": {"learner": "rbf", "rbf_ridge": 2}})
    assert config_loc(bad.value.errors()[0]["loc"]) == ["network", "rbf_ridge"]


def test_switching_the_learner_keeps_the_common_fields_and_starts_the_others_at_their_defaults():
    mlp = apply_overrides(RunConfig(), {"network.structure": "dependent", "network.hidden": [5, 5]})
    rbf = apply_overrides(mlp, {**RBF, "network.error_limit": 1e-3})
    assert (rbf.network.structure, rbf.network.error_limit) == ("dependent", 1e-3)
    assert rbf.network == RbfNetworkSpec(learner="rbf", structure="dependent", error_limit=1e-3)
    back = apply_overrides(rbf, {"network.learner": "gaussian-mlp"})
    assert back.network.hidden == (8, 8) and back.network.structure == "dependent"  # hidden: its default again


def test_an_experiments_set_gives_each_learner_its_own_fields():
    spec = ExperimentSpec(protocol="nn-learners", runs=1, set={"network.max_iterations": 50, "network.rbf_width": 0.4})
    cells = plan(spec)
    assert [c.config.network.learner for c in cells] == ["gaussian-mlp", "rbf"] * 2
    for cell in cells:
        if cell.config.network.learner == "rbf":
            assert cell.config.network.rbf_width == 0.4 and "network.hidden" not in cell.overrides
        else:
            assert cell.config.network.max_iterations == 50
    warnings = plan_warnings(spec, cells)
    assert any("network.max_iterations" in w and "2 of the 4 cells" in w for w in warnings)
    # a field no cell's learner has, and a user's sweep beside the other learner, are refused
    with pytest.raises(SpecError) as none:
        plan(ExperimentSpec(protocol="nn-dependent", runs=1, set={"network.rbf_width": 0.4}))
    assert none.value.path == "set.network.rbf_width" and "no cell of nn-dependent" in none.value.message
    sweep = {"network.learner": ["gaussian-mlp", "rbf"], "network.hidden": [[4, 4]]}
    with pytest.raises(SpecError) as mixed:
        plan(ExperimentSpec(protocol="nn-dependent", runs=1, sweep=sweep))
    assert mixed.value.path == "sweep.network.hidden"
    # the protocol's own cells: --set network.learner=rbf runs nn-dependent's robots with the rbf learner
    rbf_cells = plan(ExperimentSpec(protocol="nn-dependent", runs=1, set=RBF))
    assert all(c.config.network.learner == "rbf" for c in rbf_cells)
    assert [c.overrides for c in rbf_cells][0] == {"robot.joints": 2, "training.size": 60}


# config_digest at commit 0e80d03, before the union (the flat network group), computed there
BEFORE_THE_UNION = {
    (): "08145bac0669844864d7ffef42fd6c68a7bc8ea28b5962b014b57fcf255e7bce",
    (("network.learner", "rbf"),): "8267da895b5b14b3246dfe9bf3741ae7a8e44f0c78a05851b75a376a936bde14",
    (
        ("network.learner", "rbf"),
        ("network.structure", "dependent"),
        ("network.rbf_width", 0.5),
    ): "f54c88b3bdf76fd2ac6ffcce28d76955aa2784477536a76b63c3339a7ac59f5d",
    (("network.hidden", (6, 6)),): "37f20610d00cb9fc043730d7e5e2f6d0249086ddf9570c2790cd98bf0807fc53",
    (("network.output", "gaussian"),): "df1b0c19ef46ccf2a17f99ab11bad4f3284f728d6d98302161a198d139eeff22",
}


@pytest.mark.parametrize("sets", list(BEFORE_THE_UNION))
def test_the_digest_reads_the_flat_group_so_earlier_digests_are_made_again(sets):
    overrides = {k: list(v) if isinstance(v, tuple) else v for k, v in sets}
    assert config_digest(apply_overrides(RunConfig(), overrides)) == BEFORE_THE_UNION[sets]


def _with_header(data: bytes, change) -> bytes:
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        arrays = {k: np.array(npz[k]) for k in npz.files}
    header = json.loads(arrays.pop("header").tobytes().decode())
    change(header)
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def test_a_checkpoint_of_an_rbf_run_from_before_the_union_resumes_when_it_is_todays_run():
    cfg = apply_overrides(RunConfig(), {**TINY, **RBF, "network.structure": "dependent"})
    saved: list[bytes] = []
    whole = run_training(cfg, np.random.default_rng(4), save_checkpoint=saved.append, checkpoint_every=2)
    mlp = MlpNetworkSpec.model_validate({}).model_dump(mode="json")

    def flat(header, **mlp_fields):  # the network group as a run of before the union stored it: every field
        header["config"]["network"] = {**mlp, **mlp_fields, **header["config"]["network"]}

    legacy = _with_header(saved[0], flat)
    resumed = run_training(cfg, np.random.default_rng(999), checkpoint=legacy)
    assert resumed.metrics == whole.metrics and resumed.records == whole.records
    # another hidden drew another start (T_H): another run, not read as this one
    other = _with_header(saved[0], lambda h: flat(h, hidden=[6, 6]))
    with pytest.raises(ValueError, match="not one this version reads"):
        checkpoints.read(other, cfg, seeded=False)


def test_the_schema_tells_the_learners_apart_exactly_as_the_server_does():
    schema = RunConfig.model_json_schema()
    configs = [
        {},
        {"network": {"hidden": [4, 4]}},
        {"network": {"learner": "rbf", "rbf_width": 0.5}},
        {"network": {"learner": "rbf", "hidden": [4, 4]}},
        {"network": {"learner": "gaussian-mlp", "rbf_ridge": 0.1}},
        {"network": {"learner": "svm"}},
        {"network": {"learner": "rbf", "rbf_ridge": 2}},
    ]
    for data in configs:
        try:
            RunConfig.model_validate(data)
            server = True
        except ValidationError:
            server = False
        try:
            jsonschema.validate(data, schema)
            document = True
        except jsonschema.ValidationError:
            document = False
        assert server == document, data


def test_the_keys_list_the_learner_then_every_learners_fields_each_named():
    keys = {k.path: k for k in config_keys()}
    network = [p for p in keys if p.startswith("network.")]
    assert network[0] == "network.learner" and keys["network.learner"].type == "gaussian-mlp|rbf"
    assert keys["network.hidden"].description.startswith("gaussian-mlp only")
    assert keys["network.rbf_width"].description.startswith("rbf only") and keys["network.rbf_width"].default == 0.3
    assert keys["network.structure"].description == "" or "only" not in keys["network.structure"].description
