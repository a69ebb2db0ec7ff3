"""Plots of a training run: success rate, weights and reward terms over environment steps."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from morse.plotting.figure import pyplot, save_figure

#: Exploration events drawn as vertical lines, and their colour.
EVENT_COLOURS = {"jump": "red", "random-reset": "red", "return": "green"}


def _value(x: Any) -> float:
    return float("nan") if x is None else float(x)


def _series(history: list[dict[str, Any]], key: str) -> dict[str, list[float]]:
    """``{name: one value per row}`` of the ``key`` dicts (``weights``, ``terms``); NaN where missing."""
    names = list(dict.fromkeys(name for r in history for name in r.get(key) or {}))
    return {n: [_value((r.get(key) or {}).get(n)) for r in history] for n in names}


def plot_run(history: list[dict[str, Any]], path: str | Path, title: str = "") -> Path:
    """A run's curves against env steps, one row of ``metrics.jsonl`` per point; events as vertical lines.

    Panels: success rate (per epoch, and P, the recent-episode rate the explorer judges), each weight, and,
    when the rows have them, each reward term (the mean episode sum of the term). Jumps and random resets
    are red lines, returns to the best point green.

    Args:
        history: Rows with ``env_steps``, ``success_rate``, ``perf``, ``weights`` and optionally ``terms``
            and ``event`` (:meth:`morse.trainer.run_dir.RunDir.read_metrics`, ``TrainResult.history``).
        path: Image file to write (atomically); the suffix picks the format.
        title: Title of the top panel.

    Raises:
        ValueError: For an empty ``history``.
    """
    if not history:
        raise ValueError("plot_run: no metrics rows to plot")
    plt = pyplot()

    steps = [r["env_steps"] for r in history]
    weights, terms = _series(history, "weights"), _series(history, "terms")
    panels = 3 if terms else 2
    fig, axes = plt.subplots(panels, 1, figsize=(7, 5.5 if panels == 2 else 8), sharex=True)
    ax1, ax2 = axes[0], axes[1]
    ax1.plot(steps, [_value(r.get("success_rate")) for r in history], alpha=0.4, label="epoch success")
    ax1.plot(steps, [_value(r.get("perf")) for r in history], label="P (recent)")
    ax1.set_ylabel("success rate")
    ax1.set_ylim(-0.02, 1.02)
    ax1.legend(loc="upper left")
    for name, ys in weights.items():
        ax2.plot(steps, ys, label=name)
    ax2.set_ylabel("weight c")
    if weights:
        ax2.legend(loc="upper left", fontsize=8, ncol=2)
    if terms:
        for name, ys in terms.items():
            axes[2].plot(steps, ys, label=name)
        axes[2].set_ylabel("term (episode sum)")
        axes[2].legend(loc="upper left", fontsize=8, ncol=2)
    for r in history:
        colour = EVENT_COLOURS.get(r.get("event"))
        if colour is not None:
            for ax in axes:
                ax.axvline(r["env_steps"], color=colour, lw=0.6, alpha=0.6)
    axes[-1].set_xlabel("environment steps")
    if title:
        ax1.set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)
