"""Two samples of a metric compared: the difference of means with its 95 % interval and a named test.

MODEL.md reports mean ± std over 30 runs and no test; the project adds them where two configurations are
compared (the ablations, ``motionlearn compare``, the dashboard's compare view):

- **paired** (the runs share seeds: the same experiment seed, so run r of both draws the same targets and
  the same search and network seeds): the mean of the per-run differences, a t interval on them and the
  Wilcoxon signed-rank test (exact for small n, as scipy chooses);
- **unpaired** (other seeds): the difference of means, Welch's t interval (Welch-Satterthwaite degrees of
  freedom) and Welch's t test.

Fewer than ``FEW`` values on a side gets a warning: the interval is wide and the test has little power.
Non-finite values (a run that reached no number) are dropped, pairwise where paired.
"""

from __future__ import annotations

import math
from typing import Any, TypeGuard

import numpy as np

__all__ = ["FEW", "PAIRED_TEST", "UNPAIRED_TEST", "compare_samples", "paired_stats", "t_interval", "welch_stats"]

FEW = 5
"""Below this many values on a side a comparison carries a warning."""
PAIRED_TEST = "paired t interval, Wilcoxon signed-rank p"
UNPAIRED_TEST = "Welch t interval and p"


def _finite(x: Any) -> TypeGuard[float]:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _spread(x: np.ndarray) -> float:
    """Sample std; exactly 0 for equal values (numpy's mean can leave a 1e-17 residue)."""
    return 0.0 if np.ptp(x) == 0 else float(x.std(ddof=1))


def t_interval(x: np.ndarray) -> tuple[float, float, list[float]]:
    """(mean, sample std, the mean's 95 % t interval) of at least two values: one sample's, or a paired
    comparison's differences."""
    from scipy import stats  # start-up time: scipy loads only when statistics are computed

    n, mean, sd = int(x.size), float(x.mean()), _spread(x)
    half = float(stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n)
    return mean, sd, [mean - half, mean + half]


def paired_stats(default: list[float | None], alternative: list[float | None]) -> dict[str, Any]:
    """Paired comparison of per-run values (same index = same seed); pairs with a non-finite side dropped:
    ``{"default", "alternative": {"mean", "std"}, "diff", "ci95", "p", "n", "effect"}`` (``effect``: the mean
    difference over its std)."""
    pairs = [(float(a), float(b)) for a, b in zip(default, alternative) if _finite(a) and _finite(b)]
    n = len(pairs)
    d = np.array([p[0] for p in pairs], dtype=float)
    a = np.array([p[1] for p in pairs], dtype=float)

    def side(x: np.ndarray) -> dict[str, float | None]:
        return {"mean": float(x.mean()) if n else None, "std": _spread(x) if n > 1 else None}

    out: dict[str, Any] = {
        "default": side(d),
        "alternative": side(a),
        "diff": None,
        "ci95": None,
        "p": None,
        "n": n,
        "effect": None,
    }
    if n == 0:
        return out
    diff = a - d
    mean = float(diff.mean())
    out["diff"] = mean
    if n < 2:
        return out
    from scipy import stats  # start-up time: scipy loads only when statistics are computed

    _, sd, out["ci95"] = t_interval(diff)
    if np.all(diff == 0):
        out["p"], out["effect"] = 1.0, 0.0
        return out
    out["effect"] = mean / sd if sd > 0 else math.copysign(math.inf, mean)
    out["p"] = float(stats.wilcoxon(a, d).pvalue)
    return out


def welch_stats(base: list[float | None], other: list[float | None]) -> dict[str, Any]:
    """Unpaired comparison: ``other``'s mean minus ``base``'s, Welch's 95 % t interval and Welch's t test p
    (``{"diff", "ci95", "p", "n": [n_base, n_other]}``; interval and p null below two values a side; two
    constant samples: a zero-width interval, p 1 if equal else 0)."""
    x = np.array([float(v) for v in base if _finite(v)], dtype=np.float64)
    y = np.array([float(v) for v in other if _finite(v)], dtype=np.float64)
    out: dict[str, Any] = {"diff": None, "ci95": None, "p": None, "n": [int(x.size), int(y.size)]}
    if not x.size or not y.size:
        return out
    diff = float(y.mean() - x.mean())
    out["diff"] = diff
    if x.size < 2 or y.size < 2:
        return out
    vx, vy = _spread(x) ** 2 / x.size, _spread(y) ** 2 / y.size
    if vx + vy == 0:
        out["ci95"], out["p"] = [diff, diff], 1.0 if diff == 0 else 0.0
        return out
    from scipy import stats  # start-up time, as above

    dof = (vx + vy) ** 2 / (vx**2 / (x.size - 1) + vy**2 / (y.size - 1))
    half = float(stats.t.ppf(0.975, dof)) * math.sqrt(vx + vy)
    out["ci95"] = [diff - half, diff + half]
    out["p"] = float(2 * stats.t.sf(abs(diff) / math.sqrt(vx + vy), dof))
    return out


def compare_samples(base: list[float | None], other: list[float | None], paired: bool) -> dict[str, Any]:
    """``other`` against ``base``: ``{"test", "paired", "difference", "ci95", "p", "n", "warning"}``; ``n``
    the pairs (paired) or the smaller side; ``warning`` a sentence below ``FEW`` values, else null."""
    if paired:
        st = paired_stats(base, other)
        out = {
            "test": PAIRED_TEST,
            "paired": True,
            "difference": st["diff"],
            "ci95": st["ci95"],
            "p": st["p"],
            "n": st["n"],
        }
    else:
        st = welch_stats(base, other)
        out = {
            "test": UNPAIRED_TEST,
            "paired": False,
            "difference": st["diff"],
            "ci95": st["ci95"],
            "p": st["p"],
            "n": min(st["n"]),
        }
    out["warning"] = (
        f"n = {out['n']} < {FEW}: the interval is wide and the test has little power" if out["n"] < FEW else None
    )
    return out
