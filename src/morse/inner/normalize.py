"""Running observation (and return) normalisation, as SB3's ``VecNormalize``; part of the learner's state.

The statistics are float64 tensors on the learner's device. A batch's own mean and variance are taken in
the batch's dtype, as NumPy takes them (float32 observations: float32 moments, folded into the float64
statistics); on the CPU they are NumPy's own, computed on the tensor's memory without a copy, so a run
gives the numbers it gave when this class was written in NumPy. On another device they are torch's, the same
formula with another summation order (equal up to rounding).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


def batch_moments(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-column mean and (population) variance of ``x [n, dim]``, each ``[dim]`` in ``x``'s dtype."""
    if x.device.type == "cpu":
        a = x.detach().numpy()
        return torch.from_numpy(np.asarray(a.mean(0))), torch.from_numpy(np.asarray(a.var(0)))
    return x.mean(0), x.var(0, correction=0)


class RunningNorm:
    """``clip((x - mean) / sqrt(var + eps), -clip, clip)`` with statistics updated from every batch seen.

    Args:
        dim: Observation size.
        clip: Clip range of normalised values.
        eps: Variance floor.
        device: Where the statistics (and the normalised values) live.
    """

    def __init__(
        self, dim: int, clip: float = 10.0, eps: float = 1e-8, device: torch.device | str = "cpu"
    ) -> None:
        self.device = torch.device(device)
        self.mean = torch.zeros(dim, dtype=torch.float64, device=self.device)
        self.var = torch.ones(dim, dtype=torch.float64, device=self.device)
        self.count = 1e-4
        self.clip, self.eps = clip, eps

    def update(self, x: torch.Tensor | np.ndarray) -> None:
        """Fold a batch ``[n, dim]`` into the statistics (parallel-variance formula).

        The operations and their dtypes are NumPy's: ``b_var * n`` stays in the batch's dtype before it
        meets the float64 statistics.
        """
        x = torch.as_tensor(x, device=self.device)
        b_mean, b_var = batch_moments(x)
        n = x.shape[0]
        delta = b_mean.double() - self.mean
        tot = self.count + n
        self.mean = self.mean + delta * n / tot
        self.var = (self.var * self.count + (b_var * n).double() + delta**2 * self.count * n / tot) / tot
        self.count = tot

    def std(self) -> torch.Tensor:
        """``sqrt(var + eps)``, float64 ``[dim]``."""
        return torch.sqrt(self.var + self.eps)

    def __call__(self, x: torch.Tensor | np.ndarray, update: bool = False) -> torch.Tensor:
        """Normalised ``x [..., dim]`` as float32 (computed in float64); ``update`` folds ``x`` in first."""
        x = torch.as_tensor(x, device=self.device)
        if update:
            self.update(x)
        return ((x.double() - self.mean) / self.std()).clamp(-self.clip, self.clip).float()

    def state_dict(self) -> dict[str, Any]:
        """Mean and variance as float64 NumPy arrays (the checkpoint format; readable without torch)."""
        return {
            "mean": self.mean.cpu().numpy().copy(),
            "var": self.var.cpu().numpy().copy(),
            "count": self.count,
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.mean = torch.as_tensor(np.asarray(s["mean"]), dtype=torch.float64).to(self.device)
        self.var = torch.as_tensor(np.asarray(s["var"]), dtype=torch.float64).to(self.device)
        self.count = float(s["count"])
