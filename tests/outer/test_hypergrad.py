"""The implicit hypergradient against closed forms and finite differences."""

from __future__ import annotations

import math

import gymnasium as gym
import pytest
import torch

from morse.inner.reinforce import Reinforce, ReinforceConfig
from morse.inner.storage import RolloutBatch
from morse.outer.hypergrad import cg_solve, implicit_hypergradient, neumann_solve, solve_inverse

torch.set_default_dtype(torch.float32)


def _cos(a: torch.Tensor, b: torch.Tensor) -> float:
    a, b = a.double().flatten(), b.double().flatten()
    return float(a @ b / (a.norm() * b.norm()))


def test_quadratic_neumann_matches_exact_ift_and_finite_differences():
    g = torch.Generator().manual_seed(0)
    n, m = 6, 3
    M = torch.randn(n, n, generator=g, dtype=torch.float64)
    H = M @ M.T / n + 0.5 * torch.eye(n, dtype=torch.float64)
    B = torch.randn(n, m, generator=g, dtype=torch.float64)
    c = torch.randn(n, generator=g, dtype=torch.float64)
    phi0 = torch.randn(m, generator=g, dtype=torch.float64)

    def theta_star(phi):  # argmax_theta -1/2 theta^T H theta + theta^T B phi
        return torch.linalg.solve(H, B @ phi)

    inner = lambda th, ph: -0.5 * th[0] @ H @ th[0] + th[0] @ B @ ph[0]  # noqa: E731
    outer = lambda th: c @ th[0]  # noqa: E731
    exact = B.T @ torch.linalg.solve(H, c)
    eps = 1e-5
    fd = torch.stack(
        [
            (c @ theta_star(phi0 + eps * e) - c @ theta_star(phi0 - eps * e)) / (2 * eps)
            for e in torch.eye(m, dtype=torch.float64)
        ]
    )
    theta = theta_star(phi0).requires_grad_(True)
    phi = phi0.clone().requires_grad_(True)
    hg = implicit_hypergradient(inner, outer, [theta], [phi], neumann_steps=300, neumann_lr=1.0)
    assert not hg.skipped
    torch.testing.assert_close(hg.grads[0], exact, rtol=1e-6, atol=1e-8)
    torch.testing.assert_close(fd, exact, rtol=1e-6, atol=1e-8)
    # Few Neumann terms: an approximation, still pointing the right way; first order is cruder.
    hg5 = implicit_hypergradient(inner, outer, [theta], [phi], neumann_steps=5)
    fo = implicit_hypergradient(inner, outer, [theta], [phi], first_order=True)
    assert _cos(hg5.grads[0], exact) > 0.9
    assert _cos(hg5.grads[0], exact) >= _cos(fo.grads[0], exact) - 1e-9


def test_divergent_series_is_skipped():
    # G convex in theta (A negative definite): the Neumann terms grow, the update must be skipped.
    theta = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    phi = torch.ones(2, dtype=torch.float64, requires_grad=True)
    inner = lambda th, ph: 0.5 * (th[0] ** 2).sum() + th[0] @ ph[0]  # noqa: E731
    outer = lambda th: th[0].sum()  # noqa: E731
    hg = implicit_hypergradient(inner, outer, [theta], [phi], neumann_steps=5, power_iters=0, neumann_lr=0.5)
    assert hg.skipped
    assert all(float(g.abs().sum()) == 0.0 for g in hg.grads)


def test_damping_keeps_an_indefinite_series_finite_and_exact():
    # A = -d2G/dtheta2 = diag(2, -1) is indefinite: undamped, the series grows along the second axis.
    h = torch.tensor([2.0, -1.0], dtype=torch.float64)
    theta = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    phi = torch.ones(2, dtype=torch.float64, requires_grad=True)
    inner = lambda th, ph: -0.5 * (h * th[0] ** 2).sum() + th[0] @ ph[0]  # noqa: E731
    outer = lambda th: th[0] @ torch.tensor([1.0, 1.0], dtype=torch.float64)  # noqa: E731
    plain = neumann_solve(inner, outer, [theta], [phi], neumann_steps=20, power_iters=10)
    assert plain.skipped
    damped = neumann_solve(inner, outer, [theta], [phi], neumann_steps=20, power_iters=10, damping=1.0)
    assert not damped.skipped
    # rho(A) = 2 -> lambda = 2, damped A = diag(4, 1), alpha = 1 / 4; truncated series in closed form.
    a_d, alpha, g = torch.tensor([4.0, 1.0], dtype=torch.float64), 0.25, torch.ones(2, dtype=torch.float64)
    expect = alpha * sum((1 - alpha * a_d) ** k for k in range(21)) * g
    torch.testing.assert_close(damped.v[0], expect, rtol=1e-4, atol=1e-9)  # rho from 10 power iterations
    with pytest.raises(ValueError, match="damping"):
        neumann_solve(inner, outer, [theta], [phi], damping=-1.0)


# --- softmax bandit with exact expectations -------------------------------------------------------------
R = torch.tensor(
    [[1.0, 0.2, 0.0], [0.0, 1.0, 0.1], [0.0, 0.1, 1.0], [0.3, 0.4, 0.4]], dtype=torch.float64
)  # [arms, K]
LAM = 0.5


def _exact_G(theta, phi):
    return torch.softmax(theta, 0) @ (R @ phi) - 0.5 * LAM * (theta**2).sum()


def _exact_J(theta):
    return torch.softmax(theta, 0) @ R[:, 0]


def _solve_inner(phi, iters=3000):
    theta = torch.zeros(R.shape[0], dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS(
        [theta],
        lr=1.0,
        max_iter=iters,
        tolerance_grad=1e-13,
        tolerance_change=1e-15,
        line_search_fn="strong_wolfe",
    )

    def closure():
        opt.zero_grad()
        loss = -_exact_G(theta, phi)
        loss.backward()
        return loss

    opt.step(closure)
    return theta.detach()


def _fd_reference(phi0, eps=1e-4):
    return torch.stack(
        [
            (_exact_J(_solve_inner(phi0 + eps * e)) - _exact_J(_solve_inner(phi0 - eps * e))) / (2 * eps)
            for e in torch.eye(R.shape[1], dtype=torch.float64)
        ]
    )


def test_softmax_bandit_exact_expectations_cosine_above_099():
    phi0 = torch.tensor([0.5, 0.8, 0.3], dtype=torch.float64)
    fd = _fd_reference(phi0)
    theta = _solve_inner(phi0).requires_grad_(True)
    phi = phi0.clone().requires_grad_(True)
    hg = implicit_hypergradient(
        lambda th, ph: _exact_G(th[0], ph[0]), lambda th: _exact_J(th[0]), [theta], [phi], neumann_steps=200
    )
    assert not hg.skipped
    assert _cos(hg.grads[0], fd) > 0.99


def test_sampled_rollouts_agree_with_finite_differences_on_average():
    """Through the real REINFORCE learner's surrogate objectives, on sampled one-step batches."""
    phi0 = torch.tensor([0.5, 0.8, 0.3], dtype=torch.float64)
    fd = _fd_reference(phi0)
    theta_star = _solve_inner(phi0).float()
    learner = Reinforce(1, gym.spaces.Discrete(4), 3, ReinforceConfig(hidden=(), l2=LAM))
    with torch.no_grad():  # a linear actor on the observation 0: logits = b = theta*
        learner.actor.net[0].weight.zero_()
        learner.actor.net[0].bias.copy_(theta_star)
    # W sees only its L2 term (zero input), so W = 0 is its optimum and its block of A is decoupled.
    names = [n for n, _ in learner.actor.named_parameters()]
    theta = [p for _, p in learner.actor.named_parameters()]
    gen = torch.Generator().manual_seed(0)
    n_env, grads = 256, []
    probs = torch.softmax(theta_star, 0)
    for _ in range(200):
        a = torch.multinomial(probs, n_env, replacement=True, generator=gen)
        rew = R[a].float().unsqueeze(0)  # [1, N, K]
        batch = RolloutBatch(
            obs=torch.zeros(1, n_env, 1),
            actions=a.unsqueeze(0),
            logp=probs.log()[a].unsqueeze(0),
            rewards=rew,
            dones=torch.ones(1, n_env),
            last_obs=torch.zeros(n_env, 1),
        )
        batch.values = (probs.float() @ R.float()).expand(1, n_env, 3)  # exact baseline
        batch.last_values = torch.zeros(n_env, 3)
        batch.advantages = rew - batch.values
        w = phi0.float().clone().requires_grad_(True)
        hg = implicit_hypergradient(
            lambda th, ph, b=batch: learner.inner_objective(
                dict(zip(names, th, strict=True)), b, ph[0].expand(2, n_env, 3)
            ),
            lambda th, b=batch: learner.task_objective(dict(zip(names, th, strict=True)), b),
            theta,
            [w],
            neumann_steps=20,
        )
        if not hg.skipped:
            grads.append(hg.grads[0])
    assert len(grads) > 100
    mean = torch.stack(grads).mean(0)
    assert _cos(mean, fd) > 0.9


# --- conjugate-gradient curvatures -----------------------------------------------------------------------
def test_cg_hessian_solves_the_damped_system_exactly():
    g = torch.Generator().manual_seed(1)
    n, m = 6, 3
    M = torch.randn(n, n, generator=g, dtype=torch.float64)
    H = M @ M.T / n + 0.5 * torch.eye(n, dtype=torch.float64)
    B = torch.randn(n, m, generator=g, dtype=torch.float64)
    c = torch.randn(n, generator=g, dtype=torch.float64)
    theta = torch.zeros(n, dtype=torch.float64, requires_grad=True)
    phi = torch.randn(m, generator=g, dtype=torch.float64, requires_grad=True)
    inner = lambda th, ph: -0.5 * th[0] @ H @ th[0] + th[0] @ B @ ph[0]  # noqa: E731
    outer = lambda th: c @ th[0]  # noqa: E731
    sol = cg_solve(inner, outer, [theta], [phi], "hessian", damping=1e-3, cg_iters=50, cg_tol=1e-12,
                   power_iters=50)  # fmt: skip
    lam = 1e-3 * float(torch.linalg.eigvalsh(H)[-1])
    expect = torch.linalg.solve(H + lam * torch.eye(n, dtype=torch.float64), c)
    assert not sol.skipped
    torch.testing.assert_close(sol.v[0], expect, rtol=1e-6, atol=1e-9)
    assert sol.alpha == pytest.approx(lam, rel=1e-6)


def test_cg_hessian_stops_at_negative_curvature_instead_of_diverging():
    h = torch.tensor([2.0, -1.0], dtype=torch.float64)  # A indefinite
    theta = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    phi = torch.ones(2, dtype=torch.float64, requires_grad=True)
    inner = lambda th, ph: -0.5 * (h * th[0] ** 2).sum() + th[0] @ ph[0]  # noqa: E731
    outer = lambda th: th[0] @ torch.tensor([0.0, 1.0], dtype=torch.float64)  # noqa: E731
    sol = cg_solve(inner, outer, [theta], [phi], "hessian", damping=0.1)
    assert not sol.skipped and torch.isfinite(sol.v[0]).all()
    # g_J lies along the negative direction: the first CG direction already has negative damped curvature.
    torch.testing.assert_close(sol.v[0], torch.tensor([0.0, 1.0], dtype=torch.float64) / sol.alpha)


def test_fisher_of_a_gaussian_policy_matches_its_closed_form():
    """Linear-Gaussian actor, mean = W x + b: the Fisher w.r.t. (W, b) is E[z z^T] / sigma^2 per action
    dimension (z = (x, 1)) and 2 per log-std; CG on the KL's Hessian solves (F + lambda I) v = g_J."""
    from morse.inner.base import mean_kl
    from morse.inner.policy import Actor

    torch.manual_seed(0)
    actor = Actor(3, gym.spaces.Box(-1, 1, (2,)), hidden=(), log_std_init=-0.5)
    obs = torch.randn(50, 3)
    names = [n for n, _ in actor.named_parameters()]
    theta = [p for _, p in actor.named_parameters()]
    kl = lambda th: mean_kl(actor, dict(zip(names, th, strict=True)), obs)  # noqa: E731
    assert float(kl(theta).detach()) == pytest.approx(0.0, abs=1e-7)
    c = [torch.randn_like(p) for p in theta]
    outer = lambda th: sum((a * b).sum() for a, b in zip(c, th, strict=True))  # noqa: E731
    sol = cg_solve(lambda th, ph: th[0].sum(), outer, theta, [], "fisher", kl=kl, damping=0.05, cg_iters=100,
                   cg_tol=1e-10, power_iters=100)  # fmt: skip
    # Closed form, in the actor's parameter order (named_parameters).
    z = torch.cat([obs, torch.ones(50, 1)], 1).double()
    zz = z.T @ z / 50 / math.exp(-1.0)  # / sigma^2 with sigma = e^-0.5
    offsets, i = {}, 0
    for n, p in zip(names, theta, strict=True):
        offsets[n], i = i, i + p.numel()
    f = torch.zeros(i, i, dtype=torch.float64)
    for d in range(2):  # action dimension d: its weight row and its bias
        ii = torch.tensor(
            [offsets["net.0.weight"] + 3 * d + j for j in range(3)] + [offsets["net.0.bias"] + d]
        )
        f[ii[:, None], ii[None, :]] = zz
    for d in range(2):
        f[offsets["log_std"] + d, offsets["log_std"] + d] = 2.0
    lam = 0.05 * float(torch.linalg.eigvalsh(f)[-1])
    g = torch.cat([x.flatten() for x in c]).double()
    expect = torch.linalg.solve(f + lam * torch.eye(i, dtype=torch.float64), g)
    got = torch.cat([x.flatten() for x in sol.v]).double()
    torch.testing.assert_close(got, expect, rtol=1e-3, atol=1e-5)


def test_solve_inverse_dispatches_and_refuses_unknown_curvatures():
    theta = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    phi = torch.ones(2, dtype=torch.float64, requires_grad=True)
    inner = lambda th, ph: -0.5 * (th[0] ** 2).sum() + th[0] @ ph[0]  # noqa: E731
    outer = lambda th: th[0].sum()  # noqa: E731
    ident = solve_inverse(inner, outer, [theta], [phi], "identity")
    torch.testing.assert_close(ident.v[0], torch.ones(2, dtype=torch.float64))
    with pytest.raises(ValueError, match="curvature"):
        solve_inverse(inner, outer, [theta], [phi], "newton")
    with pytest.raises(ValueError, match="kl"):
        solve_inverse(inner, outer, [theta], [phi], "fisher")
