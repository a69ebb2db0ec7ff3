"""Implicit-function hypergradient with a Neumann-series inverse Hessian (paper Sec. 3.2; BARFI).

Inner objective ``G(theta, phi)`` (maximised by the policy), outer objective ``J(theta)`` (task return).
At an inner optimum ``dG/dtheta = 0``, so with ``A = -d2G/dtheta2``:

    dtheta*/dphi = A^{-1} d2G/(dtheta dphi)        dJ/dphi = g_J^T A^{-1} d2G/(dtheta dphi)

We compute ``v = A^{-1} g_J`` by the Neumann series ``v ~= alpha * sum_{k=0..K} (I - alpha A)^k g_J`` with
Hessian-vector products (double backward), then ``dJ/dphi = d/dphi [v . dG/dtheta]`` with ``v`` held fixed,
one more backward. ``first_order=True`` takes ``A^{-1} ~= I`` (``v = g_J``).
Both objectives are pure functions of explicit parameter lists, so nothing reaches into a learner.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

Params = Sequence[torch.Tensor]


@dataclass
class Hypergradient:
    """Result of :func:`implicit_hypergradient`.

    Attributes:
        grads: ``dJ/dphi`` for each phi tensor (zeros when skipped).
        skipped: The Neumann series diverged (terms grew or became non-finite): do not apply this update.
        term_norms: Norm of each Neumann term ``(I - alpha A)^k g_J``, ``k = 0..K``.
        gj_norm: ``||g_J||``.
    """

    grads: list[torch.Tensor]
    skipped: bool
    term_norms: list[float]
    gj_norm: float

    @property
    def norm(self) -> float:
        return float(torch.sqrt(sum((g.double() ** 2).sum() for g in self.grads)))


def _flat_norm(ts: Sequence[torch.Tensor]) -> float:
    return float(torch.sqrt(sum((t.double() ** 2).sum() for t in ts)))


@dataclass
class InverseHVP:
    """``v ~= A^{-1} g_J`` from :func:`neumann_solve`.

    Attributes:
        v: One tensor per theta tensor.
        skipped: The series diverged (terms grew or became non-finite).
        term_norms: Norm of each Neumann term ``(I - alpha A)^k g_J``, ``k = 0..K``.
        gj_norm: ``||g_J||``.
        alpha: The Neumann step used.
    """

    v: list[torch.Tensor]
    skipped: bool
    term_norms: list[float]
    gj_norm: float
    alpha: float


def neumann_solve(
    inner: Callable[[Params, Params], torch.Tensor],
    outer: Callable[[Params], torch.Tensor],
    theta: Params,
    phi: Params,
    neumann_steps: int = 5,
    neumann_lr: float = 1.0,
    first_order: bool = False,
    power_iters: int = 3,
    growth_tol: float = 1.0,
    damping: float = 0.0,
) -> InverseHVP:
    """``v = A^{-1} g_J`` by the Neumann series (see the module docstring).

    Args:
        inner: ``G(theta, phi)``, a scalar (maximised over theta by the inner loop).
        outer: ``J(theta)``, a scalar.
        theta: Inner parameters (leaf tensors with ``requires_grad``).
        phi: Outer parameters (leaf tensors with ``requires_grad``).
        neumann_steps: K, the highest power in the series.
        neumann_lr: alpha, relative to ``1 / rho(A)`` when ``power_iters > 0``; the series converges when
            ``0 < alpha * eig(A) < 2`` for every eigenvalue.
        first_order: Use ``v = g_J`` (no inverse Hessian).
        power_iters: Estimate the spectral radius ``rho(A)`` by this many power iterations from ``g_J`` and
            use ``alpha = neumann_lr / rho``: the curvature of a policy surrogate varies by orders of
            magnitude with the batch and the weights, and a fixed alpha diverges. 0 uses ``neumann_lr`` as is.
        growth_tol: Declare divergence (skip) when the last term's norm exceeds ``growth_tol * ||g_J||``:
            the series grew, as it does along negative-curvature directions of ``A``.
        damping: Solve with ``A + lambda I`` (Levenberg-Marquardt damping), ``lambda = damping * rho(A)``
            (``damping`` itself when ``power_iters = 0``), and ``alpha = neumann_lr / (rho + lambda)``. With
            ``damping >= 1`` every eigenvalue of the damped matrix lies in ``[0, 2 rho]``, so the series
            cannot grow even where ``A`` has negative curvature (a policy surrogate far from an optimum);
            the price is a bias towards ``g_J / lambda`` along flat directions. 0 = the paper.
    """
    if damping < 0:
        raise ValueError(f"damping must be >= 0, got {damping}")
    theta, phi = list(theta), list(phi)
    g_j = torch.autograd.grad(outer(theta), theta, allow_unused=True)
    g_j = [torch.zeros_like(t) if g is None else g for g, t in zip(g_j, theta, strict=True)]
    gj_norm = _flat_norm(g_j)
    if first_order:
        return InverseHVP(g_j, False, [gj_norm], gj_norm, 1.0)
    dg = torch.autograd.grad(inner(theta, phi), theta, create_graph=True)

    def a_times(p: list[torch.Tensor]) -> list[torch.Tensor]:
        # A p = -d/dtheta (dG/dtheta . p): a Hessian-vector product by double backward.
        hp = torch.autograd.grad(dg, theta, grad_outputs=p, retain_graph=True, allow_unused=True)
        return [-(torch.zeros_like(t) if h is None else h) for t, h in zip(p, hp, strict=True)]

    alpha = neumann_lr
    lam = 0.0 if power_iters > 0 else float(damping)
    if power_iters > 0 and gj_norm > 0:
        p = [g / gj_norm for g in g_j]
        rho = 0.0
        for _ in range(power_iters):
            ap = a_times(p)
            rho = _flat_norm(ap)
            if not (rho > 0 and math.isfinite(rho)):
                break
            p = [x / rho for x in ap]
        if rho > 0 and math.isfinite(rho):
            lam = damping * rho
            alpha = neumann_lr / (rho + lam)
    elif lam > 0:
        alpha = neumann_lr / (1.0 + lam)  # no spectral estimate: assume rho(A) ~ 1
    norms = [gj_norm]
    term = [g.clone() for g in g_j]
    acc = [g.clone() for g in g_j]
    skipped = False
    for _ in range(neumann_steps):
        term = [t - alpha * (h + lam * t) for t, h in zip(term, a_times(term), strict=True)]
        norms.append(_flat_norm(term))
        if not math.isfinite(norms[-1]):
            skipped = True
            break
        acc = [a + t for a, t in zip(acc, term, strict=True)]
    if norms[-1] > growth_tol * gj_norm + 1e-12:
        skipped = True
    return InverseHVP([(alpha * a).detach() for a in acc], skipped, norms, gj_norm, alpha)


def mixed_vjp(
    inner: Callable[[Params, Params], torch.Tensor], theta: Params, phi: Params, v: Sequence[torch.Tensor]
) -> list[torch.Tensor]:
    """``d/dphi [v . dG/dtheta(theta, phi)]`` with ``v`` fixed: the hypergradient given ``v = A^{-1} g_J``.

    Cheap next to :func:`neumann_solve` (two backward passes), so an outer step can solve for ``v`` once and
    re-evaluate this after each of its small weight updates.
    """
    theta, phi = list(theta), list(phi)
    dg = torch.autograd.grad(inner(theta, phi), theta, create_graph=True)
    grads = torch.autograd.grad(dg, phi, grad_outputs=list(v), allow_unused=True)
    return [torch.zeros_like(p) if g is None else g.detach() for g, p in zip(grads, phi, strict=True)]


def implicit_hypergradient(
    inner: Callable[[Params, Params], torch.Tensor],
    outer: Callable[[Params], torch.Tensor],
    theta: Params,
    phi: Params,
    **solve_kwargs: float | int | bool,
) -> Hypergradient:
    """``dJ(theta*(phi))/dphi`` by the implicit function theorem.

    :func:`neumann_solve`, then :func:`mixed_vjp`.

    Args:
        inner: ``G(theta, phi)``.
        outer: ``J(theta)``.
        theta: Inner parameters.
        phi: Outer parameters.
        **solve_kwargs: Passed to :func:`neumann_solve` (``neumann_steps``, ``neumann_lr``, ``first_order``,
            ``power_iters``, ``growth_tol``, ``damping``).
    """
    sol = neumann_solve(inner, outer, theta, phi, **solve_kwargs)
    zeros = [torch.zeros_like(p) for p in phi]
    if sol.skipped:
        return Hypergradient(zeros, True, sol.term_norms, sol.gj_norm)
    grads = mixed_vjp(inner, theta, phi, sol.v)
    if not all(torch.isfinite(g).all() for g in grads):
        return Hypergradient(zeros, True, sol.term_norms, sol.gj_norm)
    return Hypergradient(grads, False, sol.term_norms, sol.gj_norm)
