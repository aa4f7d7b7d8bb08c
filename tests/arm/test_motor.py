"""RK4 motor plants against their closed-form step responses."""

import numpy as np
import pytest

from motionlearn.arm.motor import PlantCoefficients, Rk4Map, rk4_step, simulate_open_loop, step_response_exact
from motionlearn.core.spec import Plant

DT, STEPS = 0.01, 400
T = np.arange(STEPS + 1) * DT

PLANTS = {
    "default 4/(s^2+12s+4)": Plant(num=4, a1=12, a0=4),
    "controller chapter 4/(s^2+5s+4)": Plant(num=4, a1=5, a0=4),
    "underdamped 9/(s^2+1.2s+9)": Plant(num=9, a1=1.2, a0=9),
    "critically damped 4/(s^2+4s+4)": Plant(num=4, a1=4, a0=4),
    "gain 2 overdamped 6/(s^2+7s+3)": Plant(num=6, a1=7, a0=3),
}


@pytest.mark.parametrize("name", PLANTS)
def test_rk4_matches_exact_step_response(name):
    plant = PLANTS[name]
    for amplitude in (1.0, -0.35):
        y = simulate_open_loop(plant, amplitude, DT, STEPS)[:, 0]
        exact = step_response_exact(plant, T, amplitude)
        err = np.abs(y - exact).max()
        print(f"{name}: amplitude {amplitude}: max |RK4 - exact| over 4 s = {err:.2e}")
        assert err < 1e-6


def test_exact_response_is_a_solution():
    """The closed form itself: starts at rest, reaches num/a0, satisfies the ODE (finite differences)."""
    for plant in PLANTS.values():
        t = np.linspace(0, 60, 300001)
        y = step_response_exact(plant, t)
        h = t[1] - t[0]
        assert abs(y[0]) < 1e-15 and abs((y[1] - y[0]) / h) < 1e-3
        assert abs(y[-1] - plant.num / plant.a0) < 1e-5
        yd = np.gradient(y, h)
        ydd = np.gradient(yd, h)
        resid = ydd + plant.a1 * yd + plant.a0 * y - plant.num
        assert np.abs(resid[10:-10]).max() < 1e-4


def test_affine_map_equals_rk4_stages():
    plants = list(PLANTS.values())
    c = PlantCoefficients.of(plants)
    step_map = Rk4Map.build(plants, DT)
    rng = np.random.default_rng(3)
    y, yd, u = (rng.normal(size=(6, len(plants))) for _ in range(3))
    a = step_map.step(y, yd, u)
    b = rk4_step(y, yd, u, DT, c.num, c.a1, c.a0)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-14)


def test_per_joint_plants_are_vectorized():
    plants = list(PLANTS.values())
    u = np.array([1.0, 0.5, -0.2, 0.8, -1.0])
    y = simulate_open_loop(plants, u, DT, STEPS)
    for j, plant in enumerate(plants):
        np.testing.assert_allclose(y[:, j], step_response_exact(plant, T, u[j]), atol=1e-6)
    # a map built for one joint equals that joint's column of the map built for all
    alone = Rk4Map.build(plants[2], DT)
    together = Rk4Map.build(plants, DT)
    assert alone.p_yv[0] == together.p_yv[2] and alone.g_v[0] == together.g_v[2]
