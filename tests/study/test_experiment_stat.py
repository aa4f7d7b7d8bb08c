"""``experiment.stat``: the mean +- std every summary, table and page shows."""

import math

import numpy as np

from motionlearn.study.experiment import stat


def test_equal_values_have_exactly_no_spread():
    """numpy leaves 1.7e-17 for three 0.1s (the dashboard drew it as error bars): the summary says 0."""
    assert np.std([0.1] * 3, ddof=1) > 0  # the residue this guards against, on this numpy
    got = stat([0.1, 0.1, 0.1])
    assert got["std"] == 0.0 and got["n"] == 3 and math.isclose(got["mean"], 0.1)
    assert stat([0.7] * 30)["std"] == 0.0


def test_spread_is_the_sample_std_of_the_finite_values():
    got = stat([1.0, 2.0, float("nan"), 4.0])
    assert got["n"] == 3 and got["mean"] == 7 / 3
    assert math.isclose(got["std"], math.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2 + (4 - 7 / 3) ** 2) / 2))
    assert stat([5.0])["std"] == 0.0 and math.isnan(stat([])["mean"])
