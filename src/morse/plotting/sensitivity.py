"""Success against a scaled outer-loop setting (the paper's sensitivity figures)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from morse.plotting.figure import pyplot, save_figure


def plot_sensitivity(rows: Sequence[dict[str, Any]], path: str | Path, param: str) -> Path:
    """Mean success per factor (log x axis) with every seed's success as a dot.

    Args:
        rows: ``{"factor", "mean", "per_seed": {seed: success}}`` per factor, in factor order.
        path: The PNG written.
        param: The scaled setting, for the labels.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    factors = np.array([r["factor"] for r in rows], dtype=float)
    ax.plot(factors, [r["mean"] for r in rows], marker="o", label="mean")
    for r in rows:
        ys = list(r["per_seed"].values())
        ax.scatter([r["factor"]] * len(ys), ys, s=12, alpha=0.5, color="gray")
    ax.axvline(1.0, color="k", lw=0.6, ls=":")
    ax.set_xscale("log")
    ax.set_xticks(factors, [f"x{f:g}" for f in factors])
    ax.set(xlabel=f"{param} (multiple of the default)", ylabel="success (deterministic)", ylim=(-0.03, 1.03))
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)
