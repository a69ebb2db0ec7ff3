"""Plots of a training run: success rate and weights over environment steps."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from morse.plotting.figure import pyplot, save_figure


def plot_run(history: list[dict[str, Any]], path: str | Path, title: str = "") -> Path:
    """Two panels: success rate (per epoch and P) and each weight, against env steps; jumps as red lines."""
    plt = pyplot()

    steps = [r["env_steps"] for r in history]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    ax1.plot(
        steps,
        [r["success_rate"] if r["success_rate"] is not None else float("nan") for r in history],
        alpha=0.4,
        label="epoch success",
    )
    ax1.plot(
        steps, [r["perf"] if r["perf"] is not None else float("nan") for r in history], label="P (recent)"
    )
    ax1.set_ylabel("success rate")
    ax1.set_ylim(-0.02, 1.02)
    ax1.legend(loc="upper left")
    for name in history[0]["weights"]:
        ax2.plot(steps, [r["weights"][name] for r in history], label=name)
    for r in history:
        if r.get("event") in ("jump", "return", "random-reset"):
            for ax in (ax1, ax2):
                ax.axvline(
                    r["env_steps"], color="red" if r["event"] != "return" else "green", lw=0.6, alpha=0.6
                )
    ax2.set_ylabel("weight c")
    ax2.set_xlabel("environment steps")
    ax2.legend(loc="upper left", fontsize=8, ncol=2)
    if title:
        ax1.set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)
