"""One outer step of the bi-level loop: the hypergradient of task success and the weight updates it makes.

``dJ/dphi = g_J^T C^{-1} d2G/(dtheta dphi)`` (:mod:`morse.outer.hypergrad`): ``v = C^{-1} g_J`` is solved
once per outer step; ``G`` depends on phi only through the weights tensor ``W = w_phi(s)``
(``[T + 1, N, K]``), so each weight update computes ``U = dJ/dW = d/dW [v . dG/dtheta]`` at the current
weights (:func:`~morse.outer.hypergrad.mixed_vjp` with ``W`` as the outer variable; ``G`` is not linear in
``W`` once advantages are normalised, so ``U`` is recomputed) and back-propagates it through the weights
network: ``dJ/dphi = U . dW/dphi``.

With ``cfg.hyper_estimator = "unroll"`` each update takes ``U = dJ(theta_k)/dW`` through ``cfg.unroll_steps``
differentiable inner steps instead (:func:`~morse.outer.metagrad.unrolled_hypergradient`, recomputed at the
updated weights as ``U`` is); the gate, the step scaling and the projection are the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from morse.outer.hypergrad import mixed_vjp, solve_inverse
from morse.outer.metagrad import unrolled_hypergradient
from morse.weights.weights import RewardWeights


@dataclass
class HyperStep:
    """What one outer step did.

    Attributes:
        norm: ``||dJ/dc||`` of the first update (None: no task signal, or the solve failed).
        gate: The signal gate of the first update (0 without task signal; None when the solve failed).
        updates: Weight updates applied.
        skipped: The solve (or the hypergradient) was not finite: nothing was applied.
    """

    norm: float | None = None
    gate: float | None = None
    updates: int = 0
    skipped: bool = False


def signal_gate(dj_dw: torch.Tensor, z_full: float) -> float:
    """Step scale in ``[0, 1]`` from the hypergradient's per-env contributions ``dj_dw [T + 1, N, K]``.

    ``dJ/dc`` is the sum over envs of ``u_n = sum_t dJ/dW[t, n]``; ``z = ||mean_n u|| / ||se_n u||`` is about
    1 when the envs disagree at random and large when they agree. The gate is
    ``clip((z - 1) / (z_full - 1), 0, 1)`` (``TrainConfig.hyper_signal_z``; 0 = no gate: 1 for any signal).
    """
    u = dj_dw.sum(0).double()  # [N, K]
    mean = u.mean(0)
    if not float(mean.norm()) > 0:
        return 0.0
    if not z_full:
        return 1.0
    se = u.std(0) / math.sqrt(u.shape[0]) if u.shape[0] > 1 else torch.zeros_like(mean)
    z = float(mean.norm() / se.norm()) if float(se.norm()) > 0 else math.inf
    return float(np.clip((z - 1.0) / (z_full - 1.0), 0.0, 1.0))


def _step_scaled(opt: torch.optim.Optimizer, lr_scale: float) -> None:
    """``opt.step()`` with every group's learning rate times ``lr_scale`` for this step only (Adam's
    moments see the raw gradient; the signal gate scales the step it takes)."""
    lrs = [group["lr"] for group in opt.param_groups]
    for group in opt.param_groups:
        group["lr"] = group["lr"] * lr_scale
    try:
        opt.step()
    finally:
        for group, lr in zip(opt.param_groups, lrs, strict=True):
            group["lr"] = lr


def _log_step(c: torch.Tensor, dj_dc: torch.Tensor, gate: float, lr_log: float) -> torch.Tensor:
    """The change of ``c [K]`` that moves ``u = log |c|`` by ``lr_log * gate`` RMS along ``dJ/du = c dJ/dc``
    (``dj_dc [K]``): ``c (exp(du) - 1)``. A weight at exactly 0 stays there; no weight changes sign."""
    dj_du = c * dj_dc
    norm = float(dj_du.double().norm())
    if not norm > 0:
        return torch.zeros_like(c)
    du = dj_du * (lr_log * gate * math.sqrt(c.numel()) / norm)
    return c * torch.expm1(du)


def _rms_scale(grads: list[torch.Tensor], gate: float) -> float:
    """The step scale that moves parameters with gradients ``grads`` by their learning rate times ``gate``
    RMS per parameter: ``gate sqrt(P) / ||grads||`` (0 for a zero gradient)."""
    norm = float(torch.cat([g.double().flatten() for g in grads]).norm())
    return gate * math.sqrt(sum(g.numel() for g in grads)) / norm if norm > 0 else 0.0


def hyper_step(
    learner: Any, weights: RewardWeights, weight_opt: torch.optim.Optimizer, cfg: Any, batch: Any
) -> HyperStep:
    """Solve ``v = C^{-1} g_J`` on ``batch``, then up to ``cfg.max_weight_updates`` weight updates.

    With ``cfg.weight_step = "rms"`` a step moves ``c`` by ``cfg.lr_coef`` per component (RMS) in the
    hypergradient's direction, scaled by the signal gate (:func:`signal_gate`); ``delta_psi`` moves by
    ``cfg.lr_net`` times its gradient in the same units (``weight_opt`` is plain SGD with those learning
    rates). With ``"adam"``, ``weight_opt`` is Adam on the raw hypergradient, its learning rates scaled
    by the gate for the step. With ``"log"``, ``c`` moves by :func:`_log_step` (``cfg.lr_log`` RMS in
    ``log |c|``) and ``delta_psi`` as with ``"rms"``. A relative ``delta_psi`` (``cfg.state_correction``)
    is normalised by its own gradient instead, each of its parameters moving by ``cfg.lr_net`` RMS (as
    the paper's Adam moves them). No step is taken when no episode of the batch succeeded (``R_task`` is 0
    everywhere: no task signal) or the gate is shut; the updates stop after ``min_weight_updates`` while
    the gate is partly open, after ``max_weight_updates`` at full signal. With
    ``cfg.hyper_estimator = "unroll"`` there is no solve: each update unrolls ``cfg.unroll_steps`` inner
    steps (its ``norm`` is then on the scale of the unrolled step size, not comparable with the implicit
    one's).

    Args:
        learner: The inner learner (:class:`morse.inner.base.Learner`), after its update on ``batch``.
        weights: The reward weights (updated in place, then projected into their box).
        weight_opt: Their optimiser.
        cfg: The run's :class:`~morse.trainer.config.TrainConfig`.
        batch: The epoch's prepared :class:`~morse.inner.storage.RolloutBatch`.
    """
    if not bool(batch.rewards[..., 0].any()):
        return HyperStep(gate=0.0)
    named = list(learner.actor.named_parameters())
    names, theta = [n for n, _ in named], [p for _, p in named]
    phi = list(weights.parameters())
    w_obs = batch.weight_obs

    def inner(th: list[torch.Tensor], ph: list[torch.Tensor]) -> torch.Tensor:
        return learner.inner_objective(dict(zip(names, th, strict=True)), batch, ph[0])

    def outer(th: list[torch.Tensor]) -> torch.Tensor:
        return learner.task_objective(dict(zip(names, th, strict=True)), batch)

    def kl(th: list[torch.Tensor]) -> torch.Tensor:
        return learner.policy_kl(dict(zip(names, th, strict=True)), batch)

    if cfg.hyper_estimator == "unroll":

        def dj_dw_at(w: torch.Tensor) -> torch.Tensor | None:
            """``dJ(theta_k)/dW [T + 1, N, K]`` at ``w``; None when it was not finite."""
            mg = unrolled_hypergradient(inner, outer, theta, [w], cfg.unroll_steps, cfg.unroll_lr)
            return None if mg.skipped else mg.grads[0]

    else:
        series = cfg.curvature in ("neumann", "identity")
        sol = solve_inverse(
            inner,
            outer,
            theta,
            [weights(w_obs).detach().requires_grad_(True)],
            curvature=cfg.curvature,
            kl=kl,
            damping=cfg.curvature_damping,
            iters=cfg.neumann_steps if series else cfg.cg_iters,
            neumann_lr=cfg.neumann_lr,
        )
        if sol.skipped:
            return HyperStep(skipped=True)

        def dj_dw_at(w: torch.Tensor) -> torch.Tensor | None:
            """``U = d/dW [v . dG/dtheta] [T + 1, N, K]`` at ``w``, ``v`` held fixed."""
            (u,) = mixed_vjp(inner, theta, [w], sol.v)
            return u

    out = HyperStep()
    adam = cfg.weight_step == "adam"
    for it in range(cfg.max_weight_updates):
        w = weights(w_obs)
        dj_dw = dj_dw_at(w.detach().requires_grad_(True))
        if dj_dw is None or not torch.isfinite(dj_dw).all():
            out.skipped = it == 0
            break
        grads = torch.autograd.grad(w, phi, grad_outputs=dj_dw, allow_unused=True)
        grads = [torch.zeros_like(p) if g is None else g for g, p in zip(grads, phi, strict=True)]
        g_norm = float(grads[0].double().norm())
        gate = signal_gate(dj_dw, cfg.hyper_signal_z)
        if it == 0:
            out.norm, out.gate = g_norm, gate
        if gate <= 0.0 or not g_norm > 0:
            break
        scale = 1.0 if adam else _rms_scale(grads[:1], gate)
        net_scale = scale if adam or not weights.relative else _rms_scale(grads[1:], gate)
        weight_opt.zero_grad(set_to_none=True)
        for i, (p, g) in enumerate(zip(phi, grads, strict=True)):
            p.grad = -g * (scale if i == 0 else net_scale)  # the optimiser minimises; we ascend J
        if cfg.weight_step == "log":  # c's SGD group has lr lr_coef: this gradient makes it take the log step
            phi[0].grad = -_log_step(phi[0].detach(), grads[0], gate, cfg.lr_log) / cfg.lr_coef
        _step_scaled(weight_opt, gate if adam else 1.0)
        weights.project()
        out.updates += 1
        if it + 1 >= cfg.min_weight_updates and gate < 1.0:
            break
    return out
