"""The learner protocol: what the outer loop needs from any inner RL algorithm.

A learner owns an actor and a K-head critic. Besides acting and updating, it exposes its objectives as pure
functions of explicit actor parameters, so the hypergradient composes ``torch.autograd.grad`` calls on them:

* ``inner_objective(params, batch, w)`` is ``G(theta, phi)``: the importance-ratio surrogate of the shaped
  advantage (GAE of ``w(s_t) . R_t``, normalised as the update normalises it) minus the L2 penalty the
  update applies, so that ``dG/dtheta`` at ``theta_old`` is the direction the learner's update takes.
* ``task_objective(params, batch)`` is ``J(theta)``: the same surrogate on the task component's advantage.
* ``policy_kl(params, batch)`` is the mean KL from the current policy (the Fisher curvature's source).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch
from torch.func import functional_call

from morse.inner.policy import Actor, Critic, functional_log_prob
from morse.inner.storage import RolloutBatch


class Learner(Protocol):
    actor: Actor
    critic: Critic

    def transform_obs(self, obs: torch.Tensor | np.ndarray, update: bool) -> torch.Tensor:
        """Raw observations ``[N, obs_dim]`` to the policy's input on the learner's device (e.g. running
        normalisation; ``update`` folds them into its statistics)."""

    def act(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample actions and log-probs for ``obs [N, obs_dim]``."""

    def prepare(self, batch: RolloutBatch) -> RolloutBatch:
        """Fill values, per-component advantages and returns."""

    def update(self, batch: RolloutBatch, w: torch.Tensor) -> dict[str, float]:
        """Inner RL update on a prepared batch with (detached) weights ``w [T + 1, N, K]`` (at ``obs`` and
        ``last_obs``)."""

    def inner_objective(
        self, params: dict[str, torch.Tensor], batch: RolloutBatch, w: torch.Tensor
    ) -> torch.Tensor:
        """``G(theta, phi)``."""

    def task_objective(self, params: dict[str, torch.Tensor], batch: RolloutBatch) -> torch.Tensor:
        """``J(theta)``."""

    def policy_kl(self, params: dict[str, torch.Tensor], batch: RolloutBatch) -> torch.Tensor:
        """Mean ``KL(pi_theta_now || pi_params)`` over the batch."""

    def reset_policy(self) -> None:
        """Reset the whole actor and the critic's last layer (and their optimiser state)."""

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def surrogate(
    actor: Actor, params: dict[str, torch.Tensor], batch: RolloutBatch, adv: torch.Tensor
) -> torch.Tensor:
    """Importance-ratio surrogate of the return: ``sum_t pi_theta / pi_old * adv`` averaged over envs.

    Summing over the ``T`` steps of each env's rollout (rather than averaging over steps) puts the policy
    term on the scale of a return, so an L2 penalty in ``G`` regularises rather than dominates.

    Args:
        adv: Advantages, shape ``[T, N]``.
    """
    logp = functional_log_prob(actor, params, batch.obs, batch.actions)
    return (torch.exp(logp - batch.logp) * adv).sum(0).mean()


def l2(params: dict[str, torch.Tensor]) -> torch.Tensor:
    return sum((p**2).sum() for p in params.values())


def shaped_gae(batch: RolloutBatch, w: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """GAE of the shaped reward ``w(s_t) . R_t`` with the baseline ``w(s) . V(s)``, shape ``[T, N]``.

    ``delta_t = w_t . R_t + gamma (1 - d_t) w_{t+1} . V_{t+1} - w_t . V_t`` and
    ``A_t = delta_t + gamma lam (1 - d_t) A_{t+1}``, where ``w_T``, ``V_T`` are at ``last_obs``. Linear in
    ``w``, differentiably; for constant weights it equals ``sum_k w_k A_k`` of the per-component GAEs. With
    ``lam = 1`` it is the shaped discounted return (bootstrapped where the rollout cut an episode) minus
    the baseline: REINFORCE's advantage.

    Args:
        batch: A prepared batch (``values``, ``last_values`` filled), rewards ``[T, N, K]``.
        w: Weights at ``batch.obs`` and ``batch.last_obs``, ``[T + 1, N, K]``
            (:attr:`RolloutBatch.weight_obs` through the weights).
        gamma: Discount.
        lam: GAE lambda.
    """
    t_len = batch.n_steps
    if w.shape[0] != t_len + 1:
        raise ValueError(
            f"shaped_gae: weights must be [T + 1, N, K] = [{t_len + 1}, ...], got {list(w.shape)}"
        )
    v_all = torch.cat([batch.values, batch.last_values.unsqueeze(0)], 0)  # [T + 1, N, K]
    wv = (w * v_all).sum(-1)  # [T + 1, N]
    nonterm = 1.0 - batch.dones
    delta = (w[:-1] * batch.rewards).sum(-1) + gamma * nonterm * wv[1:] - wv[:-1]
    out, last = [], torch.zeros_like(delta[0])
    for t in range(t_len - 1, -1, -1):
        last = delta[t] + gamma * lam * nonterm[t] * last
        out.append(last)
    return torch.stack(out[::-1])


def normalize(adv: torch.Tensor) -> torch.Tensor:
    """``(adv - mean) / (std + 1e-8)`` over all entries (differentiable), as PPO normalises advantages."""
    return (adv - adv.mean()) / (adv.std() + 1e-8)


def mean_kl(actor: Actor, params: dict[str, torch.Tensor], obs: torch.Tensor) -> torch.Tensor:
    """``mean_s KL(pi_params0(.|s) || pi_params(.|s))`` with ``params0`` = ``params`` detached.

    Zero at ``params``, with zero gradient there; its Hessian is the policy's Fisher information.

    Args:
        obs: Observations ``[..., obs_dim]``.
    """
    net = {k.removeprefix("net."): v for k, v in params.items() if k.startswith("net.")}
    out = functional_call(actor.net, net, (obs,))
    if actor.discrete:
        logp = torch.log_softmax(out, -1)
        logp0 = logp.detach()
        return (logp0.exp() * (logp0 - logp)).sum(-1).mean()
    log_std = params["log_std"]
    log_std0, mu0 = log_std.detach(), out.detach()
    var, var0 = torch.exp(2 * log_std), torch.exp(2 * log_std0)
    kl = log_std - log_std0 + (var0 + (mu0 - out) ** 2) / (2 * var) - 0.5
    return kl.sum(-1).mean()


class SurrogateObjectives:
    """``G`` and ``J`` of the learner protocol for learners with ``self.actor`` and ``self.cfg``.

    ``G`` is the objective whose gradient the learner's own update follows at ``theta_old``: the
    importance-ratio surrogate of the shaped advantage (:func:`shaped_gae` with the learner's ``gamma`` and
    ``lam``), normalised as the update normalises it (``cfg.normalize_advantage``), minus the L2 penalty the
    update applies (``cfg.l2``). PPO's clipping does not change the surrogate's first and second derivatives
    at ratio 1, so it is left out. Both REINFORCE and PPO expose the same pure objectives to the outer loop;
    only their inner updates differ.
    """

    actor: Actor
    cfg: Any
    gae_lambda: float = 1.0

    def act(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.actor.sample(obs)

    def params(self) -> dict[str, torch.Tensor]:
        return dict(self.actor.named_parameters())

    def shaped_advantage(self, batch: RolloutBatch, w: torch.Tensor) -> torch.Tensor:
        """The advantage the update ascends, ``[T, N]``: :func:`shaped_gae`, normalised if the learner is."""
        adv = shaped_gae(batch, w, self.cfg.gamma, self.gae_lambda)
        return normalize(adv) if getattr(self.cfg, "normalize_advantage", False) else adv

    def inner_objective(
        self, params: dict[str, torch.Tensor], batch: RolloutBatch, w: torch.Tensor
    ) -> torch.Tensor:
        """``G = surrogate(shaped advantage) - (l2 / 2) ||theta||^2``; ``w`` is ``[T + 1, N, K]``."""
        g = surrogate(self.actor, params, batch, self.shaped_advantage(batch, w))
        return g - 0.5 * self.cfg.l2 * l2(params) if self.cfg.l2 else g

    def task_objective(self, params: dict[str, torch.Tensor], batch: RolloutBatch) -> torch.Tensor:
        """``J = surrogate(A_task)``."""
        return surrogate(self.actor, params, batch, batch.advantages[..., 0])

    def policy_kl(self, params: dict[str, torch.Tensor], batch: RolloutBatch) -> torch.Tensor:
        """:func:`mean_kl` over the batch's observations (its Hessian is the Fisher information)."""
        return mean_kl(self.actor, params, batch.obs)
