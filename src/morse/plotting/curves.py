"""Success-rate curves over environment steps, mean +- std over seeds (the paper's main figure)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from morse.plotting.figure import pyplot, save_figure


def plot_success_curves(groups: list[tuple[str, list[dict[str, Any]]]], path: str | Path, title: str) -> Path:
    """One line per method (label, runs with a ``curve``), shaded +- std; curves cut to the shortest run.

    A run's ``curve`` rows are ``[env_steps, success_rate, P, weights, event]``; the plotted value is P.
    """
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(7, 4))
    for label, runs in groups:
        runs = [r for r in runs if r.get("curve")]
        if not runs:
            continue
        n = min(len(r["curve"]) for r in runs)
        steps = np.array([c[0] for c in runs[0]["curve"][:n]])
        ys = np.array([[np.nan if c[2] is None else c[2] for c in r["curve"][:n]] for r in runs])
        m, s = np.nanmean(ys, 0), np.nanstd(ys, 0)
        ax.plot(steps, m, label=f"{label} (n={len(runs)})")
        ax.fill_between(steps, m - s, m + s, alpha=0.15)
    ax.set(
        xlabel="environment steps", ylabel="success rate (recent episodes)", ylim=(-0.02, 1.02), title=title
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)
