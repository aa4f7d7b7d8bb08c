"""``across``: a metric against a parameter over experiments' long-form runs, and its figure's axes."""

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from motionlearn.report.across import across, draw_across  # noqa: E402

HEADER = ["experiment", "cell", "run", "seed", "label", "protocol", "param.robot.joints", "metric", "value"]


def _lines():
    """Three experiments at 2, 3 and 4 joints, two runs each, DT_m by hand."""
    values = {"2": (20.0, 30.0), "3": (60.0, 80.0), "4": (150.0, 170.0)}
    return [
        [f"e{j}", "0", str(r), str(r), f"joints={j}", "nn-dependent", j, "DT_m", str(v)]
        for j, pair in values.items()
        for r, v in enumerate(pair)
    ]


def test_per_value_means_and_intervals_by_hand():
    result = across(HEADER, _lines(), "param.robot.joints", "DT_m")
    assert [v["x"] for v in result["values"]] == ["2", "3", "4"] and result["numeric"]
    two = result["values"][0]
    assert two["n"] == 2 and two["mean"] == 25.0 and math.isclose(two["std"], math.sqrt(50.0))
    half = 12.706204736174707 * math.sqrt(50.0) / math.sqrt(2)  # t(0.975, 1) * s / sqrt(n)
    assert math.isclose(two["ci95"][0], 25.0 - half) and math.isclose(two["ci95"][1], 25.0 + half)


def test_an_integer_parameter_gets_integer_ticks():
    """robot.joints 2, 3, 4: ticks at whole numbers only (matplotlib's default put them at 2.25, 2.5...)."""
    fig, ax = plt.subplots()
    try:
        draw_across(ax, across(HEADER, _lines(), "param.robot.joints", "DT_m"), "DT_m (mu)")
        fig.canvas.draw()
        lo, hi = ax.get_xlim()
        shown = [t for t in ax.get_xticks() if lo <= t <= hi]
        assert shown and all(float(t).is_integer() for t in shown), shown
    finally:
        plt.close(fig)
