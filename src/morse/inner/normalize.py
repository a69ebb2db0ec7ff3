"""Running observation normalisation (as SB3's ``VecNormalize``), part of the learner's state."""

from __future__ import annotations

from typing import Any

import numpy as np


class RunningNorm:
    """``clip((x - mean) / sqrt(var + eps), -clip, clip)`` with statistics updated from every batch seen.

    Args:
        dim: Observation size.
        clip: Clip range of normalised values.
        eps: Variance floor.
    """

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8) -> None:
        self.mean = np.zeros(dim, dtype=np.float64)
        self.var = np.ones(dim, dtype=np.float64)
        self.count = 1e-4
        self.clip, self.eps = clip, eps

    def update(self, x: np.ndarray) -> None:
        """Fold a batch ``[n, dim]`` into the statistics (parallel-variance formula)."""
        b_mean, b_var, n = x.mean(0), x.var(0), x.shape[0]
        delta = b_mean - self.mean
        tot = self.count + n
        self.mean = self.mean + delta * n / tot
        self.var = (self.var * self.count + b_var * n + delta**2 * self.count * n / tot) / tot
        self.count = tot

    def __call__(self, x: np.ndarray, update: bool = False) -> np.ndarray:
        if update:
            self.update(x)
        return np.clip((x - self.mean) / np.sqrt(self.var + self.eps), -self.clip, self.clip).astype(
            np.float32
        )

    def state_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": self.count}

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.mean, self.var, self.count = np.asarray(s["mean"]), np.asarray(s["var"]), float(s["count"])
