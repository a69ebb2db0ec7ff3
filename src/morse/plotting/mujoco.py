"""MuJoCo figures from an experiment's results: weight trajectories in PCA space (paper Fig. fig:mujocopca)
and a landscape of success over the weights (paper Fig. fig:mujocoplane)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from morse.plotting.figure import pyplot, save_figure
from morse.utils.optional import require


def _pca(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and the top-2 principal axes (rows) of ``points [M, K]``."""
    mean = points.mean(0)
    _, _, vt = np.linalg.svd(points - mean, full_matrices=False)
    axes = vt[:2] if vt.shape[0] >= 2 else np.vstack([vt, np.zeros_like(vt)])
    return mean, axes


def _curve_weights(runs: list[dict[str, Any]], who: str) -> np.ndarray:
    """The weights of every curve row of every run, ``[M, K]``; a clear error when there are none."""
    rows = [c[3] for r in runs for c in r.get("curve") or []]
    if not rows:
        raise ValueError(f"{who}: none of the {len(runs)} runs has a curve with weights to plot")
    lengths = sorted({len(w) for w in rows})
    if len(lengths) != 1:
        raise ValueError(f"{who}: the runs' weight vectors differ in length ({lengths})")
    return np.array(rows, dtype=np.float64)


def plot_weight_pca(runs: list[dict[str, Any]], path: str | Path, title: str) -> Path:
    """One panel per method: the weight trajectory of each seed projected on the top-2 PCs of all visited
    weights; colour = outer-loop progress, red = points where a jump landed."""
    plt = pyplot()

    methods = sorted({r["method"] for r in runs})
    allw = _curve_weights(runs, "plot_weight_pca")
    mean, axes = _pca(allw)
    fig, axs = plt.subplots(1, len(methods), figsize=(4 * len(methods), 3.6), squeeze=False)
    for ax, m in zip(axs[0], methods, strict=True):
        for r in (r for r in runs if r["method"] == m and r.get("curve")):
            w = np.array([c[3] for c in r["curve"]])
            z = (w - mean) @ axes.T
            ax.scatter(z[:, 0], z[:, 1], c=np.linspace(0, 1, len(z)), cmap="viridis", s=8)
            jumps = [i for i, c in enumerate(r["curve"]) if c[4] == "jump" and i + 1 < len(z)]
            ax.scatter(z[[i + 1 for i in jumps], 0], z[[i + 1 for i in jumps], 1], c="red", s=25, marker="x")
        ax.set(title=m, xlabel="PC 1", ylabel="PC 2")
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_success_landscape(
    runs: list[dict[str, Any]], path: str | Path, title: str, oracle: np.ndarray | None = None
) -> Path:
    """Success over the weights, from every epoch of every run: (weights at the epoch, success of the
    episodes in it) projected on the top-2 PCs and interpolated on a grid (nearest-neighbour fill)."""
    plt = pyplot()
    griddata = require("scipy.interpolate", "plot", "The success landscape").griddata
    from scipy.spatial import QhullError

    pts = [(c[3], c[1]) for r in runs for c in r.get("curve") or [] if c[1] is not None]
    if not pts:
        raise ValueError("plot_success_landscape: no run has an epoch with a success rate to plot")
    w = np.array([p[0] for p in pts], dtype=np.float64)
    s = np.array([p[1] for p in pts], dtype=np.float64)
    mean, axes = _pca(w)
    z = (w - mean) @ axes.T
    gx, gy = np.meshgrid(
        np.linspace(z[:, 0].min(), z[:, 0].max(), 120), np.linspace(z[:, 1].min(), z[:, 1].max(), 120)
    )
    fill = griddata(z, s, (gx, gy), method="nearest")
    try:
        grid = griddata(z, s, (gx, gy), method="linear")
        grid = np.where(np.isnan(grid), fill, grid)
    except (QhullError, ValueError):  # degenerate point sets (e.g. constant weights only): no triangulation
        grid = fill
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    im = ax.contourf(gx, gy, grid, levels=20, cmap="viridis", vmin=0, vmax=1)
    ax.scatter(z[:, 0], z[:, 1], c="white", s=2, alpha=0.4)
    if oracle is not None:
        zo = (oracle - mean) @ axes.T
        ax.scatter([zo[0]], [zo[1]], marker="*", s=200, c="red", label="Oracle")
        ax.legend()
    fig.colorbar(im, ax=ax, label="success rate")
    ax.set(title=title, xlabel="PC 1", ylabel="PC 2")
    fig.tight_layout()
    return save_figure(fig, path)
