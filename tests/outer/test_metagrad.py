"""The unrolled meta-gradient against its closed form, the implicit function and finite differences."""

from __future__ import annotations

import pytest
import torch

from morse.outer.hypergrad import cg_solve, mixed_vjp, neumann_solve, solve_inverse
from morse.outer.metagrad import unrolled_hypergradient

DT = torch.float64


def _quadratic(seed: int = 0, n: int = 6, m: int = 3):
    """``A, B, c, D, theta_0, W`` of ``G = -1/2 theta^T A theta + theta^T B W`` (A positive definite) and
    ``J = c . theta + 1/2 theta^T D theta``."""
    g = torch.Generator().manual_seed(seed)
    M = torch.randn(n, n, generator=g, dtype=DT)
    A = M @ M.T / n + 0.5 * torch.eye(n, dtype=DT)
    B = torch.randn(n, m, generator=g, dtype=DT)
    c = torch.randn(n, generator=g, dtype=DT)
    N = torch.randn(n, n, generator=g, dtype=DT)
    D = (N + N.T) / 4
    theta0 = torch.randn(n, generator=g, dtype=DT)
    w = torch.randn(m, generator=g, dtype=DT)
    return A, B, c, D, theta0, w


def _inner(A, B):
    return lambda th, ph: -0.5 * th[0] @ A @ th[0] + th[0] @ B @ ph[0]


@pytest.mark.parametrize("k", [1, 2, 5])
def test_k_unrolled_steps_match_the_closed_form(k):
    A, B, c, D, theta0, w0 = _quadratic()
    alpha = 0.3 / float(torch.linalg.eigvalsh(A)[-1])
    eye = torch.eye(len(theta0), dtype=DT)
    decay = torch.linalg.matrix_power(eye - alpha * A, k)
    dtheta_dw = (eye - decay) @ torch.linalg.solve(A, B)  # (I - (I - alpha A)^k) A^{-1} B
    theta_k = decay @ theta0 + dtheta_dw @ w0
    expected = dtheta_dw.T @ (c + D @ theta_k)  # J quadratic: g_J at theta_k
    outer = lambda th: c @ th[0] + 0.5 * th[0] @ D @ th[0]  # noqa: E731
    w = w0.clone().requires_grad_(True)
    mg = unrolled_hypergradient(_inner(A, B), outer, [theta0], [w], steps=k, lr=alpha, normalize=False)
    assert not mg.skipped and mg.alpha == alpha and len(mg.grad_norms) == k
    assert mg.grads[0].shape == w.shape
    torch.testing.assert_close(mg.grads[0], expected, rtol=1e-10, atol=1e-12)


def test_normalised_step_is_lr_rms_per_parameter_and_keeps_the_closed_form():
    A, B, c, _, theta0, w0 = _quadratic(seed=1)
    w = w0.clone().requires_grad_(True)
    outer = lambda th: c @ th[0]  # noqa: E731
    mg = unrolled_hypergradient(_inner(A, B), outer, [theta0], [w], steps=3, lr=0.01)
    g0 = B @ w0 - A @ theta0
    assert mg.alpha == pytest.approx(0.01 * len(theta0) ** 0.5 / float(g0.norm()), rel=1e-12)
    plain = unrolled_hypergradient(_inner(A, B), outer, [theta0], [w], steps=3, lr=mg.alpha, normalize=False)
    torch.testing.assert_close(mg.grads[0], plain.grads[0], rtol=1e-12, atol=0)


@pytest.mark.parametrize("k", [1, 3, 8])
def test_k_steps_equal_the_neumann_series_with_k_terms(k):
    """Linear J: the unroll is the repo's Neumann solve with K = k - 1 at the same alpha, then mixed_vjp."""
    A, B, c, _, theta0, w0 = _quadratic(seed=2)
    alpha = 0.5 / float(torch.linalg.eigvalsh(A)[-1])
    inner, outer = _inner(A, B), (lambda th: c @ th[0])
    theta, w = theta0.clone().requires_grad_(True), w0.clone().requires_grad_(True)
    sol = neumann_solve(
        inner, outer, [theta], [w], neumann_steps=k - 1, neumann_lr=alpha, power_iters=0, growth_tol=1e9
    )
    (series,) = mixed_vjp(inner, [theta], [w], sol.v)
    mg = unrolled_hypergradient(inner, outer, [theta0], [w], steps=k, lr=alpha, normalize=False)
    torch.testing.assert_close(mg.grads[0], series, rtol=1e-10, atol=1e-12)


def test_many_steps_approach_the_implicit_function():
    """As k grows (alpha = 1 / rho(A)), the unroll converges to the implicit B^T A^{-1} c (the repo's CG
    solve + mixed_vjp); the error falls monotonically."""
    A, B, c, _, theta0, w0 = _quadratic(seed=3)
    inner, outer = _inner(A, B), (lambda th: c @ th[0])
    theta, w = theta0.clone().requires_grad_(True), w0.clone().requires_grad_(True)
    exact = B.T @ torch.linalg.solve(A, c)
    cg = cg_solve(
        inner, outer, [theta], [w], "hessian", damping=1e-12, cg_iters=2 * len(theta0), cg_tol=1e-13
    )
    (implicit,) = mixed_vjp(inner, [theta], [w], cg.v)
    torch.testing.assert_close(implicit, exact, rtol=1e-8, atol=1e-10)
    # The trainer's entry point (its CG stops at a 1e-3 residual): the same answer to that tolerance.
    sol = solve_inverse(inner, outer, [theta], [w], curvature="hessian", damping=1e-12, iters=len(theta0))
    torch.testing.assert_close(mixed_vjp(inner, [theta], [w], sol.v)[0], exact, rtol=1e-2, atol=1e-4)
    alpha = 1.0 / float(torch.linalg.eigvalsh(A)[-1])
    errors = []
    for k in (1, 5, 25, 400):
        mg = unrolled_hypergradient(inner, outer, [theta0], [w], steps=k, lr=alpha, normalize=False)
        errors.append(float((mg.grads[0] - implicit).norm() / implicit.norm()))
    assert errors == sorted(errors, reverse=True)
    assert errors[0] > 0.1 and errors[-1] < 1e-6


def _nonlinear():
    g = torch.Generator().manual_seed(4)
    x = torch.randn(5, 3, generator=g, dtype=DT)
    m = torch.randn(5, generator=g, dtype=DT)

    def inner(th, ph):  # nonlinear in theta and in W ([T + 1, N, K] = [5, 2, 2]); L2 as the learners have
        score = torch.tanh(x @ th[0] + th[1])  # [5]
        adv = (ph[0] ** 2).sum((1, 2)) - ph[0].mean()
        return (score * adv).sum() - 0.25 * ((th[0] ** 2).sum() + th[1] ** 2)

    def outer(th):
        return (torch.sin(x @ th[0]) * m).sum() + torch.cos(th[1])

    theta0 = [torch.randn(3, generator=g, dtype=DT), torch.tensor(0.3, dtype=DT)]
    w0 = torch.randn(5, 2, 2, generator=g, dtype=DT)
    return inner, outer, theta0, w0


@pytest.mark.parametrize("k", [1, 3])
def test_unroll_matches_finite_differences_on_a_nonlinear_problem(k):
    inner, outer, theta0, w0 = _nonlinear()
    alpha = 0.05

    def j_after(w: torch.Tensor) -> float:  # J after k plain ascent steps, by plain autograd.grad
        th = [t.clone().requires_grad_(True) for t in theta0]
        for _ in range(k):
            dg = torch.autograd.grad(inner(th, [w]), th)
            th = [(t + alpha * d).detach().requires_grad_(True) for t, d in zip(th, dg, strict=True)]
        return float(outer(th).detach())

    eps = 1e-6
    fd = torch.zeros_like(w0)
    for idx in range(w0.numel()):
        e = torch.zeros(w0.numel(), dtype=DT)
        e[idx] = eps
        e = e.view_as(w0)
        fd.view(-1)[idx] = (j_after(w0 + e) - j_after(w0 - e)) / (2 * eps)
    w = w0.clone().requires_grad_(True)
    mg = unrolled_hypergradient(inner, outer, theta0, [w], steps=k, lr=alpha, normalize=False)
    assert not mg.skipped and float(fd.abs().max()) > 1e-3
    torch.testing.assert_close(mg.grads[0], fd, rtol=1e-6, atol=1e-8)


def test_leaves_theta_untouched_and_skips_non_finite():
    inner, outer, theta0, w0 = _nonlinear()
    theta = [t.clone().requires_grad_(True) for t in theta0]
    w = w0.clone().requires_grad_(True)
    mg = unrolled_hypergradient(inner, outer, theta, [w], steps=2, lr=1e-3)
    assert not mg.skipped and all(t.grad is None for t in theta) and w.grad is None
    blown = unrolled_hypergradient(inner, lambda th: outer(th) * float("inf"), theta, [w], steps=2)
    assert blown.skipped and blown.grads[0].shape == w.shape and not blown.grads[0].any()
    nan_g = unrolled_hypergradient(lambda th, ph: inner(th, ph) * float("nan"), outer, theta, [w], steps=1)
    assert nan_g.skipped and not nan_g.grads[0].any()


def test_invalid_settings_are_refused():
    inner, outer, theta0, w0 = _nonlinear()
    w = w0.clone().requires_grad_(True)
    with pytest.raises(ValueError, match="steps must be >= 1, got 0"):
        unrolled_hypergradient(inner, outer, theta0, [w], steps=0)
    with pytest.raises(ValueError, match=r"lr must be > 0, got 0\.0"):
        unrolled_hypergradient(inner, outer, theta0, [w], lr=0.0)
