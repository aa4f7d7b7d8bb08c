"""Closed-loop simulation: behaviour, an independent ODE solver, the scalar loop, the exact table."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from motionlearn.arm.fuzzy import fuzzy_output
from motionlearn.arm.sim import (
    ResponseTable,
    Simulator,
    decode_codes,
    overshoot,
    settling_time,
    simulate_reference,
)
from motionlearn.core.spec import ControllerSpec, Plant, RobotSpec, RunConfig, SimSpec

DEFAULT = Plant()  # 4 / (s^2 + 12 s + 4)
CHAPTER = Plant(a1=5.0)  # 4 / (s^2 + 5 s + 4)
UNDER = Plant(num=9.0, a1=3.0, a0=9.0)
REFS = np.array([r for r in np.linspace(-1, 1, 21) if abs(r) > 1e-9])  # 20 references, not 0


def test_closed_loop_default_behaviour():
    sim = Simulator([DEFAULT])
    traj = sim.trajectories(REFS[:, None])
    t, y = traj["t"], traj["y"][:, :, 0]
    settle = np.array([settling_time(t, y[:, i], r) for i, r in enumerate(REFS)])
    over = np.array([overshoot(y[:, i], r) for i, r in enumerate(REFS)])
    final_error = np.abs(y[-1] - REFS) / np.abs(REFS)
    shape = y / REFS  # response divided by reference
    spread = np.abs(shape - shape[:, [-1]]).max()  # against the curve for ref = 1
    late_spread = np.abs(shape - shape[:, [-1]])[t >= 3.0].max()
    print(
        f"\nsettling (2%): {settle.min():.2f}..{settle.max():.2f} s; overshoot {100 * over.min():.3f}.."
        f"{100 * over.max():.3f} %; |y(4)-ref|/|ref| <= {final_error.max():.4f}; "
        f"max |y/ref - y1| = {spread:.4f} (after 3 s: {late_spread:.4f})"
    )
    assert np.all(settle < 4.0)
    assert np.all(np.abs(settle - 2.7) < 0.1)  # prototype: about 2.7 s
    assert np.all((over > 0) & (over < 0.01))  # small overshoot (prototype about 0.5 %)
    assert np.all(final_error < 0.02)
    assert spread < 0.08  # measured 0.076, in the transient near t = 0.9 s, worst for |ref| = 0.1
    assert late_spread < 0.005  # measured 0.0029
    # zero steady-state error: with more time the error vanishes
    longer = Simulator([DEFAULT], sim=SimSpec(t=12.0)).final_positions(REFS[:, None])[:, 0]
    assert np.all(np.abs(longer - REFS) < 1e-6 * np.abs(REFS) + 1e-12)


def test_closed_loop_matches_solve_ivp():
    """The same loop with each held-input step integrated by scipy (rtol 1e-10) instead of RK4."""
    refs = np.array([1.0, -0.7, 0.3, 0.05])
    plants = [DEFAULT, CHAPTER, UNDER, DEFAULT]
    ctrl, dt, steps = ControllerSpec(), 0.01, 400
    num = np.array([p.num for p in plants])
    a1 = np.array([p.a1 for p in plants])
    a0 = np.array([p.a0 for p in plants])
    n = len(refs)
    x = np.zeros(2 * n)  # positions then velocities
    y_prev, u = np.zeros(n), np.zeros(n)
    ys = [x[:n].copy()]
    for _ in range(steps):
        y = x[:n]
        u = u + ctrl.gain * fuzzy_output(refs - y, (y - y_prev) / dt)
        y_prev = y.copy()

        def rhs(_t, s, u=u):
            return np.concatenate([s[n:], num * u - a1 * s[n:] - a0 * s[:n]])

        sol = solve_ivp(rhs, (0.0, dt), x, method="DOP853", rtol=1e-10, atol=1e-13)
        x = sol.y[:, -1]
        ys.append(x[:n].copy())
    ivp = np.array(ys)
    ours = Simulator(plants).trajectories(refs)["y"]
    err = np.abs(ours - ivp).max()
    print(f"\nmax |RK4 closed loop - solve_ivp closed loop| = {err:.2e}")
    assert err < 1e-4
    assert err < 1e-6  # in fact much tighter than the source's ODE tolerance


@pytest.mark.parametrize("shape", [(3,), (5, 3), (2, 4, 3)])
def test_batched_equals_scalar_reference(shape):
    plants = (DEFAULT, CHAPTER, UNDER)
    rng = np.random.default_rng(11)
    ref = rng.uniform(-1, 1, shape)
    sim = Simulator(plants)
    batched = sim.final_positions(ref)
    scalar = np.array([simulate_reference(list(r), plants) for r in ref.reshape(-1, 3)]).reshape(shape)
    assert np.abs(batched - scalar).max() < 1e-12


@pytest.mark.parametrize("and_op,accumulation", [("prod", "max"), ("min", "sum"), ("prod", "sum")])
def test_controller_options_equal_scalar_reference(and_op, accumulation):
    ctrl = ControllerSpec(and_op=and_op, accumulation=accumulation, gain=0.3)
    spec = SimSpec(t=2.0, dt=0.02)
    ref = np.random.default_rng(5).uniform(-1, 1, (4, 2))
    batched = Simulator([DEFAULT, UNDER], ctrl, spec).final_positions(ref)
    scalar = np.array([simulate_reference(list(r), [DEFAULT, UNDER], ctrl, spec) for r in ref])
    assert np.abs(batched - scalar).max() < 1e-12


def test_result_does_not_depend_on_the_batch():
    sim = Simulator([DEFAULT, UNDER, CHAPTER])
    ref = np.random.default_rng(2).uniform(-1, 1, (50, 3))
    whole = sim.final_positions(ref)
    for i in (0, 17, 49):
        assert np.array_equal(sim.final_positions(ref[i]), whole[i])
    assert np.array_equal(sim.final_positions(ref[::-1]), whole[::-1])


def test_trajectories_shapes_and_semantics():
    sim = Simulator([DEFAULT, UNDER])
    ref = np.array([[0.5, -0.5], [1.0, 0.2], [-0.3, 0.9]])
    tr = sim.trajectories(ref)
    assert tr["t"].shape == (401,) and tr["y"].shape == (401, 3, 2) and tr["u"].shape == (401, 3, 2)
    np.testing.assert_array_equal(tr["y"][0], 0.0)  # start at home
    np.testing.assert_array_equal(tr["y"][-1], sim.final_positions(ref))
    # u_0 = gain * fuzzy(ref, 0): the first output sees v = 0
    np.testing.assert_allclose(tr["u"][0], 0.175 * fuzzy_output(ref, 0.0), rtol=1e-15)
    path = simulate_reference([0.5, -0.5], [DEFAULT, UNDER], trajectory=True)
    np.testing.assert_allclose(tr["y"][:, 0, :], np.array(path).T, atol=1e-12)


def test_final_angles_and_from_config():
    cfg = RunConfig(robot=RobotSpec(joints=2, joint_limit=90.0, plants=(DEFAULT, UNDER)))
    sim = Simulator.from_config(cfg)
    assert sim.joints == 2 and sim.steps == 400 and sim.plants == (DEFAULT, UNDER)
    q = np.array([45.0, -30.0])
    np.testing.assert_array_equal(sim.final_angles(q), sim.final_positions(q / 90.0) * 90.0)
    with pytest.raises(ValueError):
        sim.final_positions(np.zeros(3))


@pytest.mark.parametrize("bits", [1, 5, 8])
def test_table_equals_simulation_bit_for_bit(bits):
    plants = (DEFAULT, UNDER, DEFAULT, CHAPTER)  # distinct and repeated plants
    sim = Simulator(plants, joint_limit=120.0)
    table = ResponseTable.build(sim, bits)
    codes = np.repeat(np.arange(2**bits)[:, None], len(plants), axis=1)
    simulated = sim.final_positions(decode_codes(codes, bits, 120.0) / 120.0)
    assert np.array_equal(table.final_positions(codes), simulated)
    assert np.array_equal(table.final_angles(codes), sim.final_angles(decode_codes(codes, bits, 120.0)))
    # mixed codes in a batch, looked up per joint
    mixed = np.random.default_rng(0).integers(0, 2**bits, (7, 3, len(plants)))
    assert np.array_equal(table.final_positions(mixed), sim.final_positions(decode_codes(mixed, bits, 120.0) / 120.0))
    # distinct plants get distinct rows, shared plants share them
    if bits > 1:
        assert not np.array_equal(table.positions[0], table.positions[1])
    assert np.array_equal(table.positions[0], table.positions[2])


def test_table_is_cached_per_setting():
    sim = Simulator([DEFAULT] * 3)
    assert ResponseTable.build(sim, 5) is ResponseTable.build(Simulator([DEFAULT] * 3), 5)
    assert ResponseTable.build(sim, 5) is not ResponseTable.build(sim, 6)
    other = Simulator([DEFAULT] * 3, ControllerSpec(gain=0.2))
    assert ResponseTable.build(other, 5) is not ResponseTable.build(sim, 5)
    assert not ResponseTable.build(sim, 5).positions.flags.writeable


def test_settling_and_overshoot_helpers():
    t = np.arange(5.0)
    assert settling_time(t, np.array([0, 0.5, 1.1, 0.99, 1.0]), 1.0) == 3.0
    assert np.isnan(settling_time(t, np.array([0, 0.5, 1.1, 0.99, 0.9]), 1.0))
    assert overshoot(np.array([0, -0.55, -0.5]), -0.5) == pytest.approx(0.1)
    assert overshoot(np.array([0, 0.4, 0.5]), 0.5) == 0.0
