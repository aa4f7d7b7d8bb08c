"""Second-order motor plants ``num / (s^2 + a1 s + a0)`` and their RK4 integration.

State per joint: position ``y`` and velocity ``yd``; the input ``u`` is held
over each step (MODEL.md section 1). Everything is vectorized over arrays
shaped ``[..., joints]`` with per-joint coefficients shaped ``[joints]``, so
each joint may have its own plant.

Two equivalent forms of one classic RK4 step are offered:
``rk4_step`` evaluates the four stages; ``Rk4Map`` precomputes the same step
as an affine map ``x <- Phi x + Gamma u`` (for a linear plant with held input,
RK4 is exactly the degree-4 Taylor polynomial of the matrix exponential). The
simulator uses the map (three times fewer array operations); the scalar
reference loop uses the stages, which makes their agreement an independent
check.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from motionlearn.core.spec import Plant


@dataclass(frozen=True)
class PlantCoefficients:
    """Per-joint plant coefficients, each shaped [joints]."""

    num: np.ndarray
    a1: np.ndarray
    a0: np.ndarray

    @classmethod
    def of(cls, plants: Plant | Sequence[Plant]) -> PlantCoefficients:
        plants = (plants,) if isinstance(plants, Plant) else tuple(plants)
        return cls(
            np.array([p.num for p in plants], dtype=np.float64),
            np.array([p.a1 for p in plants], dtype=np.float64),
            np.array([p.a0 for p in plants], dtype=np.float64),
        )


def plant_derivative(y, yd, u, num, a1, a0):
    """Right-hand side of y'' = num u - a1 y' - a0 y, as (dy, dyd)."""
    return yd, num * u - a1 * yd - a0 * y


def rk4_step(y, yd, u, dt, num, a1, a0):
    """One classic fourth-order Runge-Kutta step with u held; returns (y, yd)."""
    k1y, k1v = plant_derivative(y, yd, u, num, a1, a0)
    k2y, k2v = plant_derivative(y + 0.5 * dt * k1y, yd + 0.5 * dt * k1v, u, num, a1, a0)
    k3y, k3v = plant_derivative(y + 0.5 * dt * k2y, yd + 0.5 * dt * k2v, u, num, a1, a0)
    k4y, k4v = plant_derivative(y + dt * k3y, yd + dt * k3v, u, num, a1, a0)
    y_next = y + dt / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
    yd_next = yd + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return y_next, yd_next


@dataclass(frozen=True)
class Rk4Map:
    """One RK4 step of each joint's plant as an affine map, coefficients shaped [joints].

    y'  = p_yy y + p_yv yd + g_y u
    yd' = p_vy y + p_vv yd + g_v u
    """

    p_yy: np.ndarray
    p_yv: np.ndarray
    p_vy: np.ndarray
    p_vv: np.ndarray
    g_y: np.ndarray
    g_v: np.ndarray

    @classmethod
    def build(cls, plants: Plant | Sequence[Plant], dt: float) -> Rk4Map:
        # 2x2 algebra written out elementwise on [joints] arrays (no matmul/BLAS), so a
        # joint's coefficients are the same bits whatever other joints are built with it.
        c = PlantCoefficients.of(plants)
        zero, one = np.zeros_like(c.num), np.ones_like(c.num)
        m = (zero, dt * one, -dt * c.a0, -dt * c.a1)  # M = dt * A, row-major
        eye = (one, zero, zero, one)
        m2 = _mat_mul(m, m)
        m3 = _mat_mul(m2, m)
        m4 = _mat_mul(m3, m)
        phi = tuple(i + a + b / 2.0 + c3 / 6.0 + d / 24.0 for i, a, b, c3, d in zip(eye, m, m2, m3, m4))
        # Input term: dt * (I + M/2 + M^2/6 + M^3/24) b, with b = (0, num): the second column.
        s = tuple(i + a / 2.0 + b / 6.0 + c3 / 24.0 for i, a, b, c3 in zip(eye, m, m2, m3))
        return cls(phi[0], phi[1], phi[2], phi[3], dt * s[1] * c.num, dt * s[3] * c.num)

    def step(self, y, yd, u):
        y_next = self.p_yy * y + self.p_yv * yd + self.g_y * u
        yd_next = self.p_vy * y + self.p_vv * yd + self.g_v * u
        return y_next, yd_next


def _mat_mul(a, b):
    """Product of 2x2 matrices given row-major as 4-tuples of arrays."""
    return (
        a[0] * b[0] + a[1] * b[2],
        a[0] * b[1] + a[1] * b[3],
        a[2] * b[0] + a[3] * b[2],
        a[2] * b[1] + a[3] * b[3],
    )


def simulate_open_loop(plants: Plant | Sequence[Plant], u: np.ndarray, dt: float, steps: int) -> np.ndarray:
    """Response to an input held constant (a step of height u) from rest, RK4 stages.

    ``u`` is shaped [..., joints]; returns y at t = 0, dt, ..., steps*dt as [steps+1, ..., joints].
    """
    c = PlantCoefficients.of(plants)
    u = np.asarray(u, dtype=np.float64)
    y = np.zeros(np.broadcast_shapes(u.shape, c.num.shape))
    yd = np.zeros_like(y)
    out = np.empty((steps + 1,) + y.shape)
    out[0] = y
    for k in range(steps):
        y, yd = rk4_step(y, yd, u, dt, c.num, c.a1, c.a0)
        out[k + 1] = y
    return out


def step_response_exact(plant: Plant, t: np.ndarray, amplitude: float = 1.0) -> np.ndarray:
    """Closed-form response from rest to a step input of height ``amplitude``.

    Under-, critically and over-damped cases by the sign of a1^2 - 4 a0.
    """
    t = np.asarray(t, dtype=np.float64)
    gain = amplitude * plant.num / plant.a0  # steady state
    disc = plant.a1**2 - 4.0 * plant.a0
    scale = plant.a1**2 + 4.0 * plant.a0
    if abs(disc) <= 1e-12 * scale:  # critically damped: double pole at -a1/2
        w = plant.a1 / 2.0
        return gain * (1.0 - (1.0 + w * t) * np.exp(-w * t))
    if disc > 0:  # two real poles p1 != p2
        root = np.sqrt(disc)
        p1 = (-plant.a1 + root) / 2.0
        p2 = (-plant.a1 - root) / 2.0
        return gain * (1.0 + (p2 * np.exp(p1 * t) - p1 * np.exp(p2 * t)) / (p1 - p2))
    sigma = plant.a1 / 2.0
    wd = np.sqrt(-disc) / 2.0
    return gain * (1.0 - np.exp(-sigma * t) * (np.cos(wd * t) + sigma / wd * np.sin(wd * t)))
