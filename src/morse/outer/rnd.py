"""Random Network Distillation (RND) novelty over reward-weight vectors (paper Sec. 4.1, App. A.2).

A fixed, randomly initialised *target* network and a trainable *predictor* both map a weight vector to an
embedding. The predictor is fitted to the target on the weights visited so far; where it has not been
trained, its prediction error is large, so ``novelty(w) = ||f_pred(w) - f_target(w)||_2`` is high far from
the visited history and low on it.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


def _mlp(in_dim: int, hidden: int, out_dim: int, generator: torch.Generator) -> nn.Sequential:
    # nn.Linear's constructor draws from the global RNG; fork it so that building an explorer leaves the
    # trainer's random stream (actions, resets) untouched: same seed, same trajectory until the first jump.
    with torch.random.fork_rng(devices=[]):
        net = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        net.append(nn.Linear(hidden, out_dim))
    with torch.no_grad():
        for layer in net:
            if isinstance(layer, nn.Linear):
                bound = 1.0 / np.sqrt(layer.in_features)
                layer.weight.uniform_(-bound * np.sqrt(3.0), bound * np.sqrt(3.0), generator=generator)
                layer.bias.uniform_(-bound, bound, generator=generator)
    return net


class RNDNovelty:
    """Novelty of weight vectors by random network distillation.

    Inputs are scaled from the weight box ``[lo, hi]`` to ``[-1, 1]`` so that one network size works for any
    bounds. The predictor is warm-started across calls to :meth:`fit` and trained full-batch on the whole
    visited history until its loss falls below ``tol`` (between ``min_iters`` and ``max_iters`` iterations;
    App. A.2 uses 1..1000).

    Args:
        lo: Lower bounds, shape ``[d]``.
        hi: Upper bounds, shape ``[d]``.
        hidden: Hidden width of both networks.
        out_dim: Embedding size.
        lr: Adam learning rate of the predictor.
        tol: Stop training once the mean squared error is below this.
        min_iters: Least number of training iterations per fit.
        max_iters: Most training iterations per fit.
        seed: Seeds both networks' initialisation.
    """

    def __init__(
        self,
        lo: np.ndarray,
        hi: np.ndarray,
        hidden: int = 64,
        out_dim: int = 16,
        lr: float = 3e-3,
        tol: float = 1e-4,
        min_iters: int = 1,
        max_iters: int = 1000,
        seed: int = 0,
    ) -> None:
        self.lo = np.asarray(lo, dtype=np.float64)
        self.hi = np.asarray(hi, dtype=np.float64)
        dim = self.lo.shape[0]
        gen = torch.Generator().manual_seed(int(seed))
        self.target = _mlp(dim, hidden, out_dim, gen).requires_grad_(False)
        self.predictor = _mlp(dim, hidden, out_dim, gen)
        self.optim = torch.optim.Adam(self.predictor.parameters(), lr=lr)
        self.tol, self.min_iters, self.max_iters = tol, min_iters, max_iters
        self.last_iters = 0
        self.last_loss = float("nan")

    def _scale(self, w: np.ndarray) -> torch.Tensor:
        w = np.atleast_2d(np.asarray(w, dtype=np.float64))
        return torch.as_tensor(2.0 * (w - self.lo) / (self.hi - self.lo) - 1.0, dtype=torch.float32)

    def fit(self, history: np.ndarray) -> int:
        """Train the predictor on visited weights.

        Args:
            history: Visited weight vectors, shape ``[M, d]``.

        Returns:
            The number of training iterations run.
        """
        x = self._scale(history)
        with torch.no_grad():
            y = self.target(x)
        it = 0
        for it in range(1, self.max_iters + 1):
            loss = ((self.predictor(x) - y) ** 2).mean()
            self.optim.zero_grad(set_to_none=True)
            loss.backward()
            self.optim.step()
            if it >= self.min_iters and loss.item() < self.tol:
                break
        self.last_iters, self.last_loss = it, float(loss.item())
        return it

    @torch.no_grad()
    def novelty(self, w: np.ndarray) -> np.ndarray:
        """Prediction error ``||f_pred(w) - f_target(w)||_2``.

        Args:
            w: Weight vectors, shape ``[N, d]`` (or ``[d]``).

        Returns:
            Novelty per vector, shape ``[N]``.
        """
        x = self._scale(w)
        return torch.linalg.vector_norm(self.predictor(x) - self.target(x), dim=-1).double().numpy()

    def state_dict(self) -> dict:
        """Everything needed to resume: both networks and the optimiser."""
        return {
            "target": self.target.state_dict(),
            "predictor": self.predictor.state_dict(),
            "optim": self.optim.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.target.load_state_dict(state["target"])
        self.predictor.load_state_dict(state["predictor"])
        self.optim.load_state_dict(state["optim"])


def softmax_choice(scores: np.ndarray, tau: float, rng: np.random.Generator, k: int = 1) -> np.ndarray:
    """Sample ``k`` distinct indices with probabilities ``softmax(tau * scores)``.

    Args:
        scores: Candidate scores, shape ``[N]``.
        tau: Inverse temperature; larger concentrates the choice on the top score (paper: tau = 10).
        rng: Random generator.
        k: How many distinct indices to draw.

    Returns:
        Chosen indices, shape ``[k]``.
    """
    z = tau * (scores - scores.max())
    p = np.exp(z)
    p /= p.sum()
    return rng.choice(len(scores), size=min(k, len(scores)), replace=False, p=p)
