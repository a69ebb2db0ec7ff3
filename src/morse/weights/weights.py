"""Reward weights ``w(s)``: a constant vector ``c`` plus an optional state-dependent correction.

``w(s) = clip(c + delta_psi(s), lo, hi)`` (the paper's additive correction) or, ``relative``,
``w(s) = clip(c * exp(delta_psi(s)), lo, hi)`` (each weight scaled by a state-dependent factor: its sign
kept, a correction the same fraction of a small weight as of a large one), where ``delta_psi`` is a small
MLP whose last layer starts at zero, so a fresh ``w`` is the constant ``c`` everywhere (App. A.2). ``c`` is
clipped to the box after every update.
The shaped reward is ``w(s) . R(s, a)`` with ``R = (R_task, R_h1..R_hn)``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


class RewardWeights(nn.Module):
    """State-dependent (or constant) reward weights.

    Args:
        init: Initial constant weights ``c``, shape ``[K]``.
        bounds: ``(lo, hi)`` box for every component.
        obs_dim: Flattened observation size (needed when ``state_dependent``).
        state_dependent: Add the ``delta_psi(s)`` network.
        hidden: Hidden width of ``delta_psi``.
        relative: The correction multiplies, ``c * exp(delta_psi(s))``, rather than adds.
    """

    def __init__(
        self,
        init: np.ndarray,
        bounds: tuple[float, float],
        obs_dim: int = 0,
        state_dependent: bool = False,
        hidden: int = 32,
        relative: bool = False,
    ) -> None:
        super().__init__()
        self.lo, self.hi = float(bounds[0]), float(bounds[1])
        self.coef = nn.Parameter(torch.as_tensor(np.asarray(init, dtype=np.float32)).clone())
        self.state_dependent = state_dependent
        self.relative = bool(relative)
        self.delta: nn.Sequential | None = None
        if state_dependent:
            if obs_dim < 1:
                raise ValueError("state-dependent weights need obs_dim >= 1")
            self.delta = nn.Sequential(nn.Linear(obs_dim, hidden), nn.Tanh(), nn.Linear(hidden, len(init)))
            self.reset_delta()

    @property
    def k(self) -> int:
        return self.coef.shape[0]

    def reset_delta(self) -> None:
        """Zero the last layer of ``delta_psi`` so that ``w(s) = c``."""
        if self.delta is not None:
            nn.init.zeros_(self.delta[-1].weight)
            nn.init.zeros_(self.delta[-1].bias)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Weights at each state.

        Args:
            obs: Observations, shape ``[..., obs_dim]``.

        Returns:
            ``w(s)``, shape ``[..., K]``.
        """
        w = self.coef.expand(*obs.shape[:-1], self.k)
        if self.delta is not None:
            w = w * torch.exp(self.delta(obs)) if self.relative else w + self.delta(obs)
        return w.clamp(self.lo, self.hi)

    @torch.no_grad()
    def set_constant(self, c: np.ndarray) -> None:
        """Jump: set ``c`` and reset ``delta_psi`` to zero."""
        self.coef.copy_(torch.as_tensor(np.asarray(c, dtype=np.float32)))
        self.reset_delta()

    @torch.no_grad()
    def project(self) -> None:
        """Clip ``c`` back into the box (after each outer update)."""
        self.coef.clamp_(self.lo, self.hi)

    def constant(self) -> np.ndarray:
        """``c`` as a float64 array ``[K]`` (on the host, wherever the weights live)."""
        return self.coef.detach().double().cpu().numpy().copy()

    def param_groups(self, lr_coef: float, lr_net: float) -> list[dict]:
        """Optimiser groups with the paper's learning rates (App. A.2: c 0.0025, delta_psi 0.0005)."""
        groups = [{"params": [self.coef], "lr": lr_coef}]
        if self.delta is not None:
            groups.append({"params": list(self.delta.parameters()), "lr": lr_net})
        return groups
