"""Aggregates with uncertainty: every number we report comes with a bootstrap 95 % CI and its n."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def bootstrap_ci(
    values: Sequence[float], level: float = 0.95, n_boot: int = 10_000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the mean.

    Args:
        values: Samples, shape ``[n]``.
        level: Coverage of the interval.
        n_boot: Bootstrap resamples.
        seed: Seed of the resampling (so reports are reproducible).

    Returns:
        ``(lo, hi)``; both equal the value when ``n == 1``.

    Raises:
        ValueError: If ``values`` is empty or holds NaN/inf.
    """
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        raise ValueError("bootstrap_ci needs at least one value")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"bootstrap_ci got non-finite values: {x[~np.isfinite(x)][:5].tolist()}")
    if x.size == 1:
        return float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(n_boot, x.size))].mean(axis=1)
    a = (1.0 - level) / 2.0
    return float(np.quantile(means, a)), float(np.quantile(means, 1.0 - a))


def summarize(values: Sequence[float], seed: int = 0) -> dict[str, float | int | list[float]]:
    """``{"mean", "std", "ci95": [lo, hi], "n"}`` of ``values`` (std is the population std, ddof=0)."""
    x = np.asarray(values, dtype=np.float64)
    lo, hi = bootstrap_ci(x, seed=seed)
    return {"mean": float(x.mean()), "std": float(x.std()), "ci95": [lo, hi], "n": int(x.size)}
