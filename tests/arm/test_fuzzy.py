"""The Sugeno controller against hand derivations and a brute-force rule engine."""

import itertools

import numpy as np
import pytest

from motionlearn.arm.fuzzy import fuzzy_output, incremental_step

# Worked by hand. mu_P(x) = clip((x+1)/2, 0, 1), mu_N = 1 - mu_P.
# e = 0.5, v = -0.2: eP .75, eN .25, vP .4, vN .6
#   min: (N,N)->0: .25, (N,P)->-1: .25, (P,N)->+1: .6, (P,P)->0: .4
#   max acc: singleton 0 -> max(.25, .4) = .4;  out = (.6 - .25) / (.25 + .4 + .6) = .35/1.25 = 0.28
#   sum acc: singleton 0 -> .65;                 out = .35 / 1.5 = 0.2333...
#   prod:    .15, .10, .45, .30 -> max: .35 / (.1 + .3 + .45) = 0.41176...;  sum: .35 / 1.0 = 0.35
# e = -0.4, v = 0.6: eP .3, eN .7, vP .8, vN .2
#   min: (N,N) .2, (N,P) .7, (P,N) .2, (P,P) .3 -> max: (.2 - .7) / (.7 + .3 + .2) = -0.41666...
#   sum acc: 0 -> .5: -.5 / 1.4 = -0.357142...
# e = 0, v = 0: everything .5 -> moment 0 -> 0
# e = 2, v = -3 (saturated): only (P,N) fires (1) -> +1;  e = -1, v = 1: only (N,P) -> -1
# e = 1, v = 1: eP 1, vP 1 -> only (P,P) -> 0 -> out 0 (moving towards target at full speed: hold)
WORKED = [
    (0.5, -0.2, "min", "max", 0.28),
    (0.5, -0.2, "min", "sum", 0.35 / 1.5),
    (0.5, -0.2, "prod", "max", 0.35 / 0.85),
    (0.5, -0.2, "prod", "sum", 0.35),
    (-0.4, 0.6, "min", "max", -0.5 / 1.2),
    (-0.4, 0.6, "min", "sum", -0.5 / 1.4),
    (0.0, 0.0, "min", "max", 0.0),
    (2.0, -3.0, "min", "max", 1.0),
    (-1.0, 1.0, "min", "max", -1.0),
    (1.0, 1.0, "min", "max", 0.0),
]


@pytest.mark.parametrize("e,v,and_op,acc,expected", WORKED)
def test_worked_points(e, v, and_op, acc, expected):
    assert fuzzy_output(e, v, and_op, acc) == pytest.approx(expected, abs=1e-12)


def brute_force(e, v, and_op, accumulation):
    """A generic zero-order Sugeno engine, one input pair at a time."""
    sets = {
        "P": lambda x: min(1.0, max(0.0, (x + 1.0) / 2.0)),
        "N": lambda x: 1.0 - min(1.0, max(0.0, (x + 1.0) / 2.0)),
    }
    rules = {("N", "N"): 0.0, ("N", "P"): -1.0, ("P", "N"): 1.0, ("P", "P"): 0.0}
    acc = {}
    for (se, sv), out in rules.items():
        a, b = sets[se](e), sets[sv](v)
        w = min(a, b) if and_op == "min" else a * b
        if accumulation == "max":
            acc[out] = max(acc.get(out, 0.0), w)
        else:
            acc[out] = acc.get(out, 0.0) + w
    den = sum(acc.values())
    return sum(k * w for k, w in acc.items()) / den if den > 0 else 0.0


@pytest.mark.parametrize("and_op,acc", list(itertools.product(["min", "prod"], ["max", "sum"])))
def test_against_brute_force(and_op, acc):
    rng = np.random.default_rng(7)
    e = rng.uniform(-1.5, 1.5, 3000)
    v = np.concatenate([rng.uniform(-1.5, 1.5, 2000), rng.normal(0, 5, 1000)])
    got = fuzzy_output(e, v, and_op, acc)
    ref = np.array([brute_force(a, b, and_op, acc) for a, b in zip(e, v)])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-14)


def test_broadcasting_symmetry_and_range():
    e = np.linspace(-2, 2, 41)[:, None]
    v = np.linspace(-2, 2, 41)[None, :]
    out = fuzzy_output(e, v)
    assert out.shape == (41, 41)
    assert np.all(np.abs(out) <= 1.0)
    np.testing.assert_allclose(fuzzy_output(-e, -v), -out, atol=1e-15)  # odd symmetry
    assert np.all(np.diff(out, axis=0) >= -1e-15)  # more error -> more push
    assert np.all(np.diff(out, axis=1) <= 1e-15)  # more speed -> less push


def test_incremental_output_and_options():
    assert incremental_step(0.3, 0.5, -0.2, 0.175) == pytest.approx(0.3 + 0.175 * 0.28)
    with pytest.raises(ValueError):
        fuzzy_output(0.0, 0.0, and_op="max")
    with pytest.raises(ValueError):
        fuzzy_output(0.0, 0.0, accumulation="min")
