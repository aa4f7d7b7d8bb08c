"""Noisy sensors (MODEL.md section 7): the vision sensor's Gaussian noise on r, phi and d_T, from the run's own
stream. Checked against the noise model's statistics, against the exact run (zero noise changes no bit; the
noisy run shares the exact run's targets), against an uninterrupted run (resume), and against a checkpoint
written by the code before sensors existed (commit 559844e), whose numbers the resumed run must reproduce."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from motionlearn.arm.kinematics import Arm
from motionlearn.search.fitness import ReachProblem, combine
from motionlearn.core.seeding import run_seed_sequence
from motionlearn.arm.sensors import Sensors
from motionlearn.core.spec import RunConfig, SensorsSpec
from motionlearn.core.paths import apply_overrides
from motionlearn.learning.training import TrainingProcess, run_training

SMALL = {
    "robot.joints": 2,
    "network.hidden": [4, 4],
    "network.structure": "dependent",
    "network.max_iterations": 200,
    "training.size": 4,
    "training.test_targets": 5,
    "haea.generations": 6,
    "haea.population": 8,
    "haea.bits": 4,
}
NOISY = {"sensors.r_sigma": 4.0, "sensors.phi_sigma": 3.0, "sensors.d_sigma": 4.0}
OLD_CHECKPOINT = Path(__file__).parents[1] / "data" / "checkpoint-559844e.npz"


def config(**extra) -> RunConfig:
    return apply_overrides(RunConfig(), {**SMALL, **extra})


def rng(run: int = 0) -> np.random.Generator:
    return np.random.default_rng(run_seed_sequence(3, run))


def test_the_perceived_polar_coordinates_have_the_stated_noise():
    arm = Arm.from_spec(RunConfig().robot)
    n = 20_000
    point = np.array([[60.0, 80.0]])  # r 100, phi 53.13 degrees
    sensors = Sensors(SensorsSpec(r_sigma=5.0, phi_sigma=3.0), arm, np.random.default_rng(1))
    inputs, seen = sensors.see(np.repeat(point, n, axis=0))
    r, phi = inputs[:, 0] * arm.vision, inputs[:, 1] * 180.0
    true_phi = np.degrees(np.arctan2(80.0, 60.0))
    for values, centre, sigma in ((r, 100.0, 5.0), (phi, true_phi, 3.0)):
        assert abs(values.mean() - centre) < 4 * sigma / np.sqrt(n)
        assert values.std(ddof=1) == pytest.approx(sigma, rel=0.03)
    assert np.allclose(np.hypot(seen[:, 0], seen[:, 1]), r)  # the position is the perceived one
    assert np.allclose(np.degrees(np.arctan2(seen[:, 1], seen[:, 0])), phi)


def test_a_perceived_angle_wraps_and_a_distance_stays_positive():
    arm = Arm.from_spec(RunConfig().robot)
    sensors = Sensors(SensorsSpec(r_sigma=50.0, phi_sigma=20.0, d_sigma=30.0), arm, np.random.default_rng(2))
    inputs, _ = sensors.see(np.repeat([[-100.0, 0.5]], 5000, axis=0))  # phi near 180
    phi = inputs[:, 1] * 180.0
    assert phi.max() <= 180.0 and phi.min() > -180.0 and (phi < 0).any() and (phi > 170).any()
    assert (inputs[:, 0] >= 0).all()
    measured = sensors.measure(np.full(5000, 10.0))
    assert measured.min() == 0.0 and (measured > 10.0).any()


def test_exact_sensors_draw_nothing_and_change_nothing():
    arm = Arm.from_spec(RunConfig().robot)
    stream = np.random.default_rng(3)
    before = stream.bit_generator.state
    sensors = Sensors(SensorsSpec(), arm, stream)
    points = np.array([[30.0, -90.0], [-10.0, 150.0]])
    inputs, seen = sensors.see(points)
    assert inputs.tobytes() == arm.network_inputs(points).tobytes() and seen is not None
    assert np.array_equal(seen, points)
    d = np.array([1.0, 2.0])
    assert sensors.measure(d) is d
    assert stream.bit_generator.state == before


def test_haea_sees_the_measured_distance_and_reports_the_true_one():
    cfg = config()
    arm = Arm.from_spec(cfg.robot)
    sensors = Sensors(SensorsSpec(d_sigma=5.0), arm, np.random.default_rng(4))
    twin = Sensors(SensorsSpec(d_sigma=5.0), arm, np.random.default_rng(4))
    target = np.array([90.0, 60.0])
    noisy, exact = ReachProblem(cfg, target, measure=sensors.measure), ReachProblem(cfg, target)
    genomes = np.random.default_rng(5).integers(0, 2, size=(30, noisy.genome_length), dtype=np.uint8)
    d = exact.details(genomes)
    expected = combine(cfg.fitness.alpha, twin.measure(d["d_T"]) / arm.vision, d["T_n"])
    assert np.array_equal(noisy.evaluate(genomes), expected)
    assert noisy.details(genomes)["d_T"].tobytes() == d["d_T"].tobytes()


@pytest.mark.parametrize("seeded", [False, True])
def test_zero_noise_is_the_exact_run_bit_for_bit(seeded):
    exact = run_training(config(), rng(), seeded=seeded)
    zero = run_training(
        config(**{"sensors.r_sigma": 0.0, "sensors.phi_sigma": 0.0, "sensors.d_sigma": 0.0}), rng(), seeded=seeded
    )
    assert exact.metrics == zero.metrics and exact.records == zero.records
    assert exact.artifacts["weights"] == zero.artifacts["weights"]


def test_a_checkpoint_from_before_sensors_resumes_to_the_old_codes_numbers():
    """Written by commit 559844e (2 DOF, seeded, seed 3, run 0, after its second target); that code's own
    uninterrupted run gave DT_m 53.50516618634152 with 3 samples and 2,602 epochs. That code's T_mmax was the
    joint limit (the default until MODEL.md section 2 made it the full range), so the run is asked for it: under
    today's default the checkpoint is refused as another config's (test_the_old_checkpoint_is_refused_...)."""
    old = config(**{"fitness.t_mmax": "joint-limit"})
    resumed = run_training(old, rng(), seeded=True, checkpoint=OLD_CHECKPOINT.read_bytes())
    fresh = run_training(old, rng(), seeded=True)
    assert resumed.metrics == fresh.metrics and resumed.records == fresh.records
    assert (fresh.metrics["DT_m"], fresh.metrics["TS_Total"], fresh.metrics["epochs_total"]) == (
        53.50516618634152,
        3,
        2602,
    )


def test_the_old_checkpoint_is_refused_under_the_new_t_mmax_default():
    with pytest.raises(ValueError, match="different config"):
        run_training(config(), rng(), seeded=True, checkpoint=OLD_CHECKPOINT.read_bytes())


def test_a_noisy_run_shares_the_exact_runs_targets_and_differs():
    exact = TrainingProcess.start(config(), rng(), seeded=True)
    noisy = TrainingProcess.start(config(**NOISY), rng(), seeded=True)
    assert exact.new_targets.tobytes() == noisy.new_targets.tobytes()
    assert exact.test_targets.tobytes() == noisy.test_targets.tobytes()
    assert exact.threshold == noisy.threshold and exact.state.params.tobytes() == noisy.state.params.tobytes()
    a, b = run_training(config(), rng(), seeded=True), run_training(config(**NOISY), rng(), seeded=True)
    assert [r["x"] for r in a.records["trained"]][:4] == [r["x"] for r in b.records["trained"]][:4]
    assert all("seen" in r and "seen" not in q for r, q in zip(b.records["trained"], a.records["trained"]))
    assert a.records["tested"] != b.records["tested"]  # the networks saw other inputs
    assert [t["x"] for t in a.records["tested"]] == [t["x"] for t in b.records["tested"]]


def test_a_resumed_noisy_run_equals_an_uninterrupted_one():
    cfg = config(**NOISY)
    saved: list[bytes] = []
    whole = run_training(cfg, rng(1), seeded=True, save_checkpoint=saved.append)
    assert len(saved) >= 3
    resumed = run_training(cfg, rng(1), seeded=True, checkpoint=saved[1])
    assert resumed.metrics == whole.metrics and resumed.records == whole.records
    assert resumed.artifacts["weights"] == whole.artifacts["weights"]
