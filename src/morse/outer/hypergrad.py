"""Implicit-function hypergradient with a Neumann-series inverse Hessian (paper Sec. 3.2; BARFI).

Inner objective ``G(theta, phi)`` (maximised by the policy), outer objective ``J(theta)`` (task return).
At an inner optimum ``dG/dtheta = 0``, so with ``A = -d2G/dtheta2``:

    dtheta*/dphi = A^{-1} d2G/(dtheta dphi)        dJ/dphi = g_J^T A^{-1} d2G/(dtheta dphi)

We compute ``v = A^{-1} g_J`` by the Neumann series ``v ~= alpha * sum_{k=0..K} (I - alpha A)^k g_J`` with
Hessian-vector products (double backward), then ``dJ/dphi = d/dphi [v . dG/dtheta]`` with ``v`` held fixed,
one more backward. ``first_order=True`` takes ``A^{-1} ~= I`` (``v = g_J``).

Away from an inner optimum (where the trainer runs: the policy is still learning) ``A`` is indefinite and
the Neumann series diverges along its negative-curvature directions. :func:`cg_solve` solves
``(C + lambda I) v = g_J`` by conjugate gradients for a curvature ``C`` that is positive semi-definite
everywhere: the Fisher information of the policy (the Hessian of the mean KL from the current policy, i.e.
the Gauss-Newton matrix of the log-likelihood; PPO's clipped step is a KL trust region, so the policy's
response to a change of the weights is closest to a natural-gradient step), or the damped Hessian ``A``
itself (CG stops at the first direction of non-positive curvature).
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


#: Curvatures of :func:`solve_inverse`: ``fisher`` / ``hessian`` by damped CG, ``neumann`` (the paper's
#: series), ``identity`` (first order, ``v = g_J``).
CURVATURES = ("fisher", "hessian", "neumann", "identity")


def _dot(a: Sequence[torch.Tensor], b: Sequence[torch.Tensor]) -> float:
    return float(sum((x.double() * y.double()).sum() for x, y in zip(a, b, strict=True)))


def _hvp_fn(
    scalar: torch.Tensor, theta: list[torch.Tensor], sign: float
) -> Callable[[list[torch.Tensor]], list[torch.Tensor]]:
    """``p -> sign * d2 scalar / dtheta2 . p`` by double backward (the first backward is done once)."""
    grads = torch.autograd.grad(scalar, theta, create_graph=True)

    def matvec(p: list[torch.Tensor]) -> list[torch.Tensor]:
        hp = torch.autograd.grad(grads, theta, grad_outputs=p, retain_graph=True, allow_unused=True)
        return [sign * (torch.zeros_like(t) if h is None else h) for t, h in zip(p, hp, strict=True)]

    return matvec


def _spectral_radius(
    matvec: Callable[[list[torch.Tensor]], list[torch.Tensor]], start: list[torch.Tensor], iters: int
) -> float:
    """``rho`` of a symmetric operator by ``iters`` power iterations from ``start`` (0 when degenerate)."""
    norm = _flat_norm(start)
    if not norm > 0:
        return 0.0
    p, rho = [x / norm for x in start], 0.0
    for _ in range(iters):
        ap = matvec(p)
        rho = _flat_norm(ap)
        if not (rho > 0 and math.isfinite(rho)):
            return 0.0
        p = [x / rho for x in ap]
    return rho


def cg_solve(
    inner: Callable[[Params, Params], torch.Tensor],
    outer: Callable[[Params], torch.Tensor],
    theta: Params,
    phi: Params,
    curvature: str = "fisher",
    kl: Callable[[Params], torch.Tensor] | None = None,
    damping: float = 0.1,
    cg_iters: int = 10,
    cg_tol: float = 1e-3,
    power_iters: int = 3,
) -> InverseHVP:
    """``v = (C + lambda I)^{-1} g_J`` by conjugate gradients, ``lambda = damping * rho(C)``.

    Args:
        inner: ``G(theta, phi)`` (for ``curvature="hessian"``: ``C = A = -d2G/dtheta2``).
        outer: ``J(theta)``.
        theta: Inner parameters (leaf tensors with ``requires_grad``).
        phi: Outer parameters (unused here; kept for the signature shared with :func:`neumann_solve`).
        curvature: ``"fisher"``: ``C = d2 KL(pi_theta0 || pi_theta) / dtheta2`` at ``theta0 = theta``, the
            Fisher information (positive semi-definite everywhere); ``"hessian"``: ``C = A``.
        kl: ``theta -> mean KL(pi_theta0 || pi_theta)`` with ``theta0`` the current (detached) parameters;
            required for ``"fisher"``.
        damping: ``lambda`` relative to the spectral radius of ``C`` (> 0: the solve is well posed even
            where ``C`` is singular, and ``v -> g_J / lambda`` along flat directions).
        cg_iters: Most CG iterations.
        cg_tol: Stop when the residual norm falls below ``cg_tol * ||g_J||``.
        power_iters: Power iterations for ``rho(C)``.

    Returns:
        :class:`InverseHVP`; ``term_norms`` holds the residual norms, ``alpha`` is ``lambda``; ``skipped``
        only when a value is non-finite. With ``"hessian"``, CG stops early at a direction of
        non-positive damped curvature (truncated Newton) and returns the solution so far.
    """
    if curvature not in ("fisher", "hessian"):
        raise ValueError(f"cg_solve: curvature must be 'fisher' or 'hessian', got {curvature!r}")
    if damping <= 0:
        raise ValueError(f"cg_solve: damping must be > 0, got {damping}")
    theta = list(theta)
    g_j = torch.autograd.grad(outer(theta), theta, allow_unused=True)
    g_j = [torch.zeros_like(t) if g is None else g.detach() for g, t in zip(g_j, theta, strict=True)]
    gj_norm = _flat_norm(g_j)
    if not gj_norm > 0:
        return InverseHVP(
            [torch.zeros_like(t) for t in theta], not math.isfinite(gj_norm), [gj_norm], gj_norm, 0.0
        )
    if curvature == "fisher":
        if kl is None:
            raise ValueError("cg_solve: curvature='fisher' needs the kl function")
        c_times = _hvp_fn(kl(theta), theta, 1.0)
    else:
        c_times = _hvp_fn(inner(theta, list(phi)), theta, -1.0)
    rho = _spectral_radius(c_times, g_j, power_iters) if power_iters > 0 else 1.0
    lam = damping * (rho if rho > 0 else 1.0)

    def matvec(p: list[torch.Tensor]) -> list[torch.Tensor]:
        return [h + lam * x for h, x in zip(c_times(p), p, strict=True)]

    x = [torch.zeros_like(g) for g in g_j]
    r = [g.clone() for g in g_j]
    d = [g.clone() for g in g_j]
    rr = _dot(r, r)
    norms = [gj_norm]
    for _ in range(cg_iters):
        ad = matvec(d)
        dad = _dot(d, ad)
        if not math.isfinite(dad):
            return InverseHVP(x, True, norms, gj_norm, lam)
        if dad <= 0:  # non-positive curvature (only possible for the Hessian): truncated Newton
            if len(norms) == 1:
                x = [g / lam for g in g_j]
            break
        step = rr / dad
        x = [xi + step * di for xi, di in zip(x, d, strict=True)]
        r = [ri - step * ai for ri, ai in zip(r, ad, strict=True)]
        rr_new = _dot(r, r)
        norms.append(math.sqrt(max(rr_new, 0.0)))
        if norms[-1] <= cg_tol * gj_norm:
            break
        d = [ri + (rr_new / rr) * di for ri, di in zip(r, d, strict=True)]
        rr = rr_new
    finite = all(torch.isfinite(xi).all() for xi in x)
    return InverseHVP([xi.detach() for xi in x], not finite, norms, gj_norm, lam)


def solve_inverse(
    inner: Callable[[Params, Params], torch.Tensor],
    outer: Callable[[Params], torch.Tensor],
    theta: Params,
    phi: Params,
    curvature: str = "fisher",
    kl: Callable[[Params], torch.Tensor] | None = None,
    damping: float = 0.1,
    iters: int = 10,
    neumann_lr: float = 1.0,
) -> InverseHVP:
    """``v ~= C^{-1} g_J`` for one of :data:`CURVATURES` (``iters``: CG iterations or Neumann terms).

    ``neumann`` is the paper's estimator (:func:`neumann_solve` with ``damping`` as its Levenberg-Marquardt
    damping, 0 for the paper's undamped series); ``identity`` returns ``v = g_J``.
    """
    if curvature not in CURVATURES:
        raise ValueError(f"unknown curvature {curvature!r}; valid: {', '.join(CURVATURES)}")
    if curvature in ("neumann", "identity"):
        return neumann_solve(
            inner,
            outer,
            theta,
            phi,
            neumann_steps=iters,
            neumann_lr=neumann_lr,
            first_order=curvature == "identity",
            damping=damping,
        )
    return cg_solve(inner, outer, theta, phi, curvature, kl, damping, iters)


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
