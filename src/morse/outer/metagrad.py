"""Meta-gradient of the outer objective through ``k`` unrolled inner ascent steps (the paper's appendix).

The alternative to the implicit function (:mod:`morse.outer.hypergrad`) that the paper's appendix compares
(Hu et al. 2020, "Learning to utilize shaping rewards"): rather than assume an inner optimum, differentiate
``J`` through the inner updates themselves. From ``theta_0`` (the actor's current parameters) take ``k``
differentiable plain gradient-ascent steps on ``G``

    theta_{i+1} = theta_i + alpha * dG/dtheta(theta_i, phi),        i = 0..k-1

and return ``dJ(theta_k)/dphi`` by autograd through the whole chain (second derivatives of ``G`` included,
``create_graph=True``). At a quadratic ``G = -1/2 theta^T A theta + theta^T B phi`` this is

    dtheta_k/dphi = (I - (I - alpha A)^k) A^{-1} B = alpha * sum_{i<k} (I - alpha A)^i B,

the implicit answer's Neumann series truncated after ``k`` terms (``k -> inf``: ``A^{-1} B``), applied to
``g_J`` at ``theta_k`` rather than at ``theta_0``. ``k = 1`` is Hu et al.'s one-step meta-gradient
``alpha * B^T g_J(theta_1)``.

Step size: plain gradient steps (no momentum, no per-coordinate scaling), so the chain stays a product of
``I - alpha A_i`` factors. ``G`` sums ``T`` steps and, without advantage normalisation (REINFORCE), scales
with the weights themselves, so a fixed ``alpha`` would take steps of a size that depends on the batch
length and the weights' scale. ``normalize=True`` (what the trainer uses) sets
``alpha = lr * sqrt(P) / ||dG/dtheta(theta_0)||`` (``P`` parameters), held constant over the ``k`` steps:
the first step moves the parameters by ``lr`` RMS per coordinate, the size of one Adam step with learning
rate ``lr`` (the inner learners' optimiser). The normaliser is a step-size choice, detached like ``lr``
itself, so the closed form above holds with that ``alpha``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

Params = Sequence[torch.Tensor]


@dataclass
class MetaGradient:
    """Result of :func:`unrolled_hypergradient`.

    Attributes:
        grads: ``dJ(theta_k)/dphi``, one tensor per phi tensor with its shape (zeros when skipped).
        skipped: A gradient, ``theta_k``, ``J`` or ``dJ/dphi`` was not finite: do not apply this update.
        alpha: The absolute step size used (``lr`` itself when ``normalize=False``).
        grad_norms: ``||dG/dtheta(theta_i)||`` for ``i = 0..k-1``.
    """

    grads: list[torch.Tensor]
    skipped: bool
    alpha: float
    grad_norms: list[float]

    @property
    def norm(self) -> float:
        return float(torch.sqrt(sum((g.double() ** 2).sum() for g in self.grads)))


def _flat_norm(ts: Sequence[torch.Tensor]) -> float:
    return float(torch.sqrt(sum((t.detach().double() ** 2).sum() for t in ts)))


def unrolled_hypergradient(
    inner: Callable[[Params, Params], torch.Tensor],
    outer: Callable[[Params], torch.Tensor],
    theta: Params,
    phi: Params,
    steps: int = 5,
    lr: float = 1e-3,
    normalize: bool = True,
) -> MetaGradient:
    """``dJ(theta_k(phi))/dphi`` through ``k = steps`` differentiable ascent steps on ``G`` (see the module).

    Args:
        inner: ``G(theta, phi)``, a scalar (maximised over theta by the inner loop).
        outer: ``J(theta)``, a scalar.
        theta: Inner parameters ``theta_0`` (any tensors; the chain starts from detached copies, so nothing
            accumulates in their ``.grad``).
        phi: Outer parameters (leaf tensors with ``requires_grad``), e.g. ``[W]`` with ``W [T + 1, N, K]``.
        steps: ``k >= 1``, the unrolled inner steps.
        lr: With ``normalize``: the first step's RMS change per parameter; else ``alpha`` itself.
        normalize: ``alpha = lr * sqrt(P) / ||dG/dtheta(theta_0)||`` (detached, fixed over the ``k`` steps).

    Returns:
        :class:`MetaGradient`: ``grads[j]`` has the shape of ``phi[j]``.

    Raises:
        ValueError: ``steps < 1`` or ``lr <= 0``.
    """
    if steps < 1:
        raise ValueError(f"unrolled_hypergradient: steps must be >= 1, got {steps}")
    if not lr > 0:
        raise ValueError(f"unrolled_hypergradient: lr must be > 0, got {lr}")
    phi = list(phi)
    zeros = [torch.zeros_like(p) for p in phi]
    th = [t.detach().requires_grad_(True) for t in theta]
    n_params = sum(t.numel() for t in th)
    alpha, norms = lr, []
    for i in range(steps):
        dg = torch.autograd.grad(inner(th, phi), th, create_graph=True, allow_unused=True)
        dg = [torch.zeros_like(t) if g is None else g for g, t in zip(dg, th, strict=True)]
        norms.append(_flat_norm(dg))
        if not math.isfinite(norms[-1]):
            return MetaGradient(zeros, True, alpha, norms)
        if i == 0 and normalize:
            if not norms[0] > 0:  # G is flat in theta: theta_k = theta_0 does not depend on phi
                return MetaGradient(zeros, False, 0.0, norms)
            alpha = lr * math.sqrt(n_params) / norms[0]
        th = [t + alpha * g for t, g in zip(th, dg, strict=True)]
    j = outer(th)
    if not torch.isfinite(j):
        return MetaGradient(zeros, True, alpha, norms)
    grads = torch.autograd.grad(j, phi, allow_unused=True)
    grads = [z if g is None else g.detach() for g, z in zip(grads, zeros, strict=True)]
    if not all(torch.isfinite(g).all() for g in grads):
        return MetaGradient(zeros, True, alpha, norms)
    return MetaGradient(grads, False, alpha, norms)
