"""Matplotlib set-up shared by the protocols' figures: headless, small PNGs.

pyplot is imported on first use only: every store, worker and API start imports
the protocols, and none of them draws.
"""

from __future__ import annotations

from pathlib import Path


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # no display on servers and CI
    import matplotlib.pyplot as plt

    return plt


def figure(width: float = 6.4, height: float = 4.0):
    fig, ax = _pyplot().subplots(figsize=(width, height), dpi=100)
    return fig, ax


def save(fig, out_dir: str | Path, name: str) -> str:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.png"
    fig.tight_layout()
    fig.savefig(path)
    _pyplot().close(fig)
    return str(path)
