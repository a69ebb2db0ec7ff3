"""Figures of the synthetic benchmark: example landscapes and optimisation paths (paper App. A.2, A.3)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from morse.plotting.figure import pyplot, save_figure


class Landscape(Protocol):
    """What the figures read of a landscape (:class:`morse.benchmarks.landscapes.Landscape` has it)."""

    name: str
    seed: int
    argmax: Sequence[float]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Values at ``x`` ``[..., 2]``, shape ``[...]``."""
        ...


_GRID = 161


def _grid(f: Landscape, n: int = _GRID) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(X, Y, Z)`` of a 2-D landscape on an ``n x n`` grid over ``[-1, 1]^2``."""
    axis = torch.linspace(-1.0, 1.0, n, dtype=torch.float64)
    xx, yy = torch.meshgrid(axis, axis, indexing="xy")
    with torch.no_grad():
        zz = f(torch.stack([xx, yy], dim=-1))
    return xx.numpy(), yy.numpy(), zz.numpy()


def _heat(ax: Any, f: Landscape) -> Any:
    xx, yy, zz = _grid(f)
    im = ax.contourf(xx, yy, zz, levels=30, cmap="viridis", vmin=0.0, vmax=1.0)
    ax.contour(xx, yy, zz, levels=10, colors="white", linewidths=0.3, alpha=0.5)
    ax.plot(
        *f.argmax,
        marker="*",
        color="gold",
        markeredgecolor="black",
        markersize=12,
        linestyle="none",
        clip_on=False,
    )
    ax.set_xlim(-1, 1)
    ax.set_ylim(-1, 1)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    return im


def plot_landscapes(landscapes: Sequence[Landscape], path: str | Path) -> Path:
    """One heatmap per landscape (2-D only), global maximum starred (paper Fig. "Example landscapes")."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(landscapes), figsize=(4.2 * len(landscapes), 3.8), squeeze=False)
    for ax, f in zip(axes[0], landscapes, strict=True):
        im = _heat(ax, f)
        ax.set_title(f"{f.name} (seed {f.seed})", fontsize=10)
    fig.colorbar(im, ax=list(axes[0]), shrink=0.85, label="f(x)")
    return save_figure(fig, path, bbox_inches="tight")


def plot_paths(
    f: Landscape, runs: Mapping[str, Mapping[str, Any]], path: str | Path, title: str = ""
) -> Path:
    """Optimisation paths of several methods on one 2-D landscape (paper Fig. "optimization path").

    Args:
        f: The landscape.
        runs: Method label -> ``{"path": [E, 2], "values": [E], "resets": [...], "returns": [...],
            "probes": [...], "x_final": [2], "f_final": float, "scatter": bool}``. ``resets``: indices
            where a jump landed; ``returns``: indices after which the search went back to the best point
            so far; ``probes``: candidates evaluated at a jump; ``scatter``: draw the points only, for
            methods that do not take steps.
        path: PNG to write.
        title: Figure title.

    Gradient steps are white lines; jumps to a sampled point are red dashed lines ending in red dots (small
    dots: candidates probed but not taken); returns to the best point are red dotted lines; the start is a
    white dot and the answer a red star. Baselines that do not move by steps (random search, CMA-ES, TPE)
    show as a cloud of white dots.
    """
    plt = pyplot()
    n = len(runs)
    cols = min(4, n)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.6 * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.axis("off")
    for ax, (label, run) in zip(axes.flat, runs.items(), strict=False):
        _heat(ax, f)
        pts = np.asarray(run["path"], dtype=float).reshape(-1, 2)
        vals = np.asarray(run["values"], dtype=float)
        jumps_to = {int(i) for i in run.get("resets", [])}
        back_after = {int(i) for i in run.get("returns", [])}
        probes = {int(i) for i in run.get("probes", [])}
        red = {"color": "red", "linewidth": 0.8, "alpha": 0.8}
        xf = np.asarray(run["x_final"], dtype=float)
        if run.get("scatter", False):
            ax.plot(pts[:, 0], pts[:, 1], marker=".", color="white", markersize=3, linestyle="none")
            ax.plot(*xf, marker="*", color="red", markeredgecolor="white", markersize=11)
            ax.set_title(f"{label}: f = {float(run['f_final']):.3f}", fontsize=9)
            continue
        ax.plot(pts[:1, 0], pts[:1, 1], marker="o", color="white", markeredgecolor="black", markersize=5)
        cur, origin, landed = 0, 0, 0  # index of the current iterate; of a probe batch's origin and choice
        for i in range(1, len(pts)):
            if i - 1 in back_after:  # went back to the best point so far
                cur = int(np.argmax(vals[:i]))
                ax.plot(*np.stack([pts[i - 1], pts[cur]]).T, linestyle=":", **red)
            if i in probes:  # a candidate evaluated at a jump: dashed from where the jump started
                if i - 1 not in probes:
                    origin = cur
                landed = i if i in jumps_to else landed
                ax.plot(*np.stack([pts[origin], pts[i]]).T, linestyle="--", **red)
                ax.plot(*pts[i], marker="o", color="red", markersize=3 if i in jumps_to else 1.5)
                continue
            if i - 1 in probes:
                cur = landed
            if i in jumps_to:
                ax.plot(*np.stack([pts[cur], pts[i]]).T, linestyle="--", **red)
                ax.plot(*pts[i], marker="o", color="red", markersize=3)
            else:
                ax.plot(*np.stack([pts[cur], pts[i]]).T, color="white", linewidth=0.9, alpha=0.9)
            cur = i
        if len(pts) - 1 in probes:  # the budget ran out during a probe batch
            cur = landed
        if not np.allclose(xf, pts[cur]):  # the answer is a remembered point, not the last iterate
            ax.plot(*np.stack([pts[cur], xf]).T, linestyle=":", **red)
        ax.plot(*xf, marker="*", color="red", markeredgecolor="white", markersize=11)
        ax.set_title(f"{label}: f = {float(run['f_final']):.3f}", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path, dpi=100, bbox_inches="tight")
