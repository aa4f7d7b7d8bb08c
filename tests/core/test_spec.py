"""The spec model: defaults follow MODEL.md, bad input names the field and the limit."""

import json

import numpy as np

import pytest
from pydantic import ValidationError

from motionlearn.study.experiment import cell_overrides, plan
from motionlearn.study.protocols.registry import PROTOCOLS
from motionlearn.core.spec import ExperimentSpec, RunConfig
from motionlearn.core.paths import SpecError, apply_overrides, parse_set_args


def test_defaults_follow_model():
    cfg = RunConfig()
    assert cfg.robot.joints == 3 and cfg.robot.lengths == (80.0,) * 3
    assert cfg.robot.joint_limit == 120 and cfg.robot.vision_distance == 240
    assert (cfg.robot.plant.num, cfg.robot.plant.a1, cfg.robot.plant.a0) == (4, 12, 4)
    assert cfg.controller.gain == 0.175 and cfg.controller.and_op == "min" and cfg.controller.accumulation == "max"
    assert cfg.sim.t == 4 and cfg.sim.dt == 0.01 and cfg.sim.steps == 400
    assert cfg.fitness.alpha == 0.9
    assert (cfg.haea.population, cfg.haea.generations, cfg.haea.bits, cfg.haea.f_min) == (12, 20, 5, -0.08)
    n = cfg.network
    assert n.sigma == 0.5 and n.learning_rate == 0.02 and n.error_limit == 1e-4 and n.max_iterations == 25000
    assert n.momentum == 0 and n.init_range == 0.5 and n.trainer == "faithful"
    assert cfg.training.queue_factor == 1.25 and cfg.training.test_targets == 200
    assert cfg.seeded.D == 4 and cfg.seeded.beta == 0.1 and cfg.seeded.threshold_init == (10, 100)


def test_json_round_trip_and_schema():
    spec = ExperimentSpec(protocol="haea-grid", runs=3, seed=7, set={"haea.population": 10})
    again = ExperimentSpec.model_validate_json(spec.model_dump_json())
    assert again == spec
    schema = ExperimentSpec.model_json_schema()
    assert "protocol" in schema["properties"]
    assert json.dumps(RunConfig.model_json_schema())


def test_models_are_immutable():
    cfg = RunConfig()
    with pytest.raises(ValidationError):
        cfg.robot.joints = 4


@pytest.mark.parametrize(
    "path, value, needle",
    [
        ("robot.joints", 9, "less than or equal to 8"),
        ("robot.joints", 0, "greater than or equal to 1"),
        ("haea.bits", 0, "greater than or equal to 1"),
        ("haea.bits", 17, "less than or equal to 16"),
        ("haea.population", 1, "greater than or equal to 2"),
        ("fitness.alpha", 1.5, "less than 1"),
        ("fitness.alpha", 0, "greater than 0"),
        ("sim.t", -1, "greater than 0"),
        ("sim.dt", 0, "greater than 0"),
        ("robot.link_lengths", [80, -1, 80], "greater than 0"),
        ("robot.nonsense", 1, "unknown field"),
    ],
)
def test_bad_values_name_field_and_limit(path, value, needle):
    with pytest.raises(SpecError) as info:
        apply_overrides(RunConfig(), {path: value})
    assert info.value.path.startswith(path.rsplit(".", 1)[0])
    assert path.split(".")[-1] in str(info.value) or path in str(info.value)
    assert needle in str(info.value)


def test_unknown_protocol_and_field():
    # the protocol is looked up where the plan is made (parsing a spec loads no protocol code)
    with pytest.raises(SpecError, match="unknown protocol") as info:
        plan(ExperimentSpec(protocol="nope"))
    assert info.value.path == "protocol"
    with pytest.raises(ValidationError, match="Extra inputs"):
        ExperimentSpec.model_validate({"protocol": "haea-grid", "bogus": 1})


def test_plan_rejects_bad_set_before_work():
    with pytest.raises(SpecError, match="set.robot.joints"):
        plan(ExperimentSpec(protocol="haea-grid", set={"robot.joints": 12}))
    with pytest.raises(SpecError, match="link_lengths"):
        plan(ExperimentSpec(protocol="haea-grid", set={"robot.link_lengths": [80, 80]}))


def test_haea_grid_cells_and_set_selection():
    grid = PROTOCOLS["haea-grid"]
    cells = plan(ExperimentSpec(protocol="haea-grid"))
    assert [(c.config.haea.population, c.config.haea.bits) for c in cells] == [
        (5, 8),
        (5, 5),
        (10, 8),
        (10, 5),
        (15, 8),
        (15, 5),
    ]
    assert all(c.config.haea.generations == 20 and c.config.targets.count == 2 for c in cells)
    # a set on an axis selects the cells with that value ...
    sel = cell_overrides(grid, ExperimentSpec(protocol="haea-grid", set={"haea.population": 10}))
    assert sel == [{"haea.population": 10, "haea.bits": 8}, {"haea.population": 10, "haea.bits": 5}]
    # ... and a value no cell has replaces it everywhere
    other = plan(ExperimentSpec(protocol="haea-grid", set={"haea.population": 7}))
    assert [(c.config.haea.population, c.config.haea.bits) for c in other] == [(7, 8), (7, 5)]


def test_sweep_replaces_cells():
    cells = plan(ExperimentSpec(protocol="haea-robots", sweep={"robot.joints": [2, 5], "haea.bits": [4]}))
    assert [(c.config.robot.joints, c.config.haea.bits) for c in cells] == [(2, 4), (5, 4)]
    assert cells[0].label == "joints=2 bits=4"


def test_parse_set_args():
    assert parse_set_args(["a.b=3", "c=[1,2]", "d=null", "e=min", "f=0.5"]) == {
        "a.b": 3,
        "c": [1, 2],
        "d": None,
        "e": "min",
        "f": 0.5,
    }
    with pytest.raises(SpecError):
        parse_set_args(["novalue"])


def test_vision_scale_multiplies_each_arm_s_reach_and_excludes_an_explicit_vision():
    from motionlearn.arm.kinematics import Arm

    for joints, reach in ((2, 160.0), (3, 240.0), (4, 320.0)):
        cfg = apply_overrides(RunConfig(), {"robot.joints": joints, "robot.vision_scale": 1.5})
        assert cfg.robot.vision_distance == 1.5 * reach
        assert Arm.from_spec(cfg.robot).vision == 1.5 * reach
        assert apply_overrides(RunConfig(), {"robot.joints": joints}).robot.vision_distance == reach
    with pytest.raises(SpecError, match="robot.vision_scale"):
        apply_overrides(RunConfig(), {"robot.vision": 300.0, "robot.vision_scale": 2})
    with pytest.raises(SpecError, match="vision_scale"):
        apply_overrides(RunConfig(), {"robot.vision_scale": 0.5})


def test_the_t_mmax_default_is_a_motor_s_full_range():
    """MODEL.md section 2 (since 2026-12-24): T_mmax = sum of each motor's full range, 240 degrees."""
    from motionlearn.arm.kinematics import Arm
    from motionlearn.search.fitness import fitness_terms, movement_max

    cfg = RunConfig()
    assert cfg.fitness.t_mmax == "full-range"
    arm = Arm.from_spec(cfg.robot)
    assert movement_max(arm) == 3 * 240.0 and movement_max(arm, "joint-limit") == 3 * 120.0
    terms = fitness_terms(np.array([60.0, -30.0, 90.0]), np.zeros(3), np.array([240.0, 0.0]), arm, 0.9)
    assert terms["T_n"] == pytest.approx(180.0 / 720.0)
