"""The pure objectives of an rsl-rl actor, in the form :func:`morse.trainer.hyperstep.hyper_step` reads.

``hyper_step`` needs a learner with ``actor.named_parameters()``, ``inner_objective(params, batch, w)``
(``G``), ``task_objective(params, batch)`` (``J``) and ``policy_kl(params, batch)``, and a batch with
``rewards [T, N, K]`` and ``weight_obs [T + 1, N, D]``. :class:`RslObjectives` provides them for rsl-rl's
``MLPModel`` actor: ``G`` is the importance-ratio surrogate (:func:`morse.inner.base.surrogate`) of the
batch-normalised shaped advantage the update ascends, exactly as morse's own PPO defines it, and ``J`` the
same surrogate of the task component's advantage.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from torch import nn
from torch.func import functional_call

from morse.inner.base import normalize, shaped_gae, surrogate


@dataclass
class Rollout:
    """One rsl-rl rollout as the outer loop reads it.

    Attributes:
        obs: The observation groups before each step, ``TensorDict [T, N]``.
        actions: Actions taken, ``[T, N, A]``.
        logp: Their log-probabilities under the behaviour policy, ``[T, N]``.
        rewards: Reward components ``(R_task, R_h1..R_hn)``, ``[T, N, K]`` (with the K-head critic, the
            heuristic components carry the time-out bootstrap ``gamma * V_k``).
        dones: 1 where an episode ended, ``[T, N]``.
        values: Critic values in reward units: ``[T, N, K]`` (K-head) or ``[T, N, 1]`` (scalar).
        last_values: Values after the last step, ``[N, K]`` or ``[N, 1]``.
        weight_obs: Inputs of ``w(s)`` at each step and after the last, ``[T + 1, N, D]``.
        task_advantages: The task component's advantage, ``[T, N]``.
        fixed_rewards: Scalar critic only: the part of rsl-rl's stored reward that does not depend on the
            weights (its time-out bootstrap ``gamma * V``), ``[T, N]``.
    """

    obs: TensorDict
    actions: torch.Tensor
    logp: torch.Tensor
    rewards: torch.Tensor
    dones: torch.Tensor
    values: torch.Tensor
    last_values: torch.Tensor
    weight_obs: torch.Tensor
    task_advantages: torch.Tensor
    fixed_rewards: torch.Tensor | None = None

    @property
    def n_steps(self) -> int:
        return self.rewards.shape[0]

    @property
    def n_envs(self) -> int:
        return self.rewards.shape[1]

    @property
    def k(self) -> int:
        return self.rewards.shape[-1]


def scalar_baseline_gae(batch: Rollout, w: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """GAE of the shaped reward ``w(s_t) . R_t + b_t`` with a scalar critic's baseline, ``[T, N]``.

    rsl-rl's own GAE with ``r_t = w_t . R_t + b_t`` (``b_t`` = ``batch.fixed_rewards``, its time-out
    bootstrap); the baseline ``V`` does not depend on ``w``, unlike :func:`morse.inner.base.shaped_gae`'s
    ``w(s) . V(s)``. Linear in ``w``, differentiably.

    Args:
        batch: The rollout, ``values [T, N, 1]``, ``last_values [N, 1]``.
        w: Weights at ``weight_obs``, ``[T + 1, N, K]`` (the last row is unused).
        gamma: Discount.
        lam: GAE lambda.
    """
    r = (w[:-1] * batch.rewards).sum(-1)
    if batch.fixed_rewards is not None:
        r = r + batch.fixed_rewards
    v = batch.values[..., 0]
    v_next = torch.cat([v[1:], batch.last_values[..., 0].unsqueeze(0)], 0)
    nonterm = 1.0 - batch.dones
    delta = r + gamma * nonterm * v_next - v
    out, last = [], torch.zeros_like(delta[0])
    for t in range(batch.n_steps - 1, -1, -1):
        last = delta[t] + gamma * lam * nonterm[t] * last
        out.append(last)
    return torch.stack(out[::-1])


class PolicyFunction(nn.Module):
    """An rsl-rl ``MLPModel`` actor as a function ``(obs, actions) -> log pi(a | s)`` of its parameters.

    It holds the actor's ``mlp`` and ``distribution`` under the actor's own names (``mlp.0.weight``,
    ``distribution.std_param``, ...), so ``torch.func.functional_call`` evaluates it at explicit
    parameters; the observation normaliser (statistics, no parameters) is the actor's.
    :meth:`named_parameters` lists the trainable ones only (a fixed ``std`` is not differentiated).
    """

    def __init__(self, actor: nn.Module) -> None:
        super().__init__()
        if getattr(actor, "distribution", None) is None or getattr(actor, "is_recurrent", False):
            raise ValueError(
                f"MorsePPO: the actor {type(actor).__name__} must be a stochastic, non-recurrent rsl-rl "
                f"model (MLPModel with distribution_cfg)"
            )
        self.mlp = actor.mlp
        self.distribution = actor.distribution
        self._latent = actor.get_latent

    def named_parameters(self, *args, **kwargs) -> Iterator[tuple[str, nn.Parameter]]:  # type: ignore[override]
        return ((n, p) for n, p in super().named_parameters(*args, **kwargs) if p.requires_grad)

    def forward(self, obs: TensorDict, actions: torch.Tensor | None = None) -> torch.Tensor | tuple:
        """``log pi(a | s)`` ``[...]`` for ``obs [...]`` and ``actions [..., A]``; without ``actions``, the
        distribution's parameters (e.g. ``(mean, std)``, each ``[..., A]``)."""
        self.distribution.update(self.mlp(self._latent(obs)))
        if actions is None:
            return self.distribution.params
        return self.distribution.log_prob(actions)


class RslObjectives:
    """``G``, ``J`` and the policy KL of an rsl-rl actor (the learner protocol ``hyper_step`` uses).

    Args:
        actor: rsl-rl's actor (``MLPModel`` with a distribution).
        critic: ``"k-head"`` (baseline ``w(s) . V(s)``, :func:`morse.inner.base.shaped_gae`) or ``"scalar"``
            (:func:`scalar_baseline_gae`).
        gamma: Discount.
        lam: GAE lambda.
        normalize_advantage: Normalise the shaped advantage over the whole batch, as rsl-rl does unless
            ``normalize_advantage_per_mini_batch`` (then ``G`` still normalises over the batch).
    """

    def __init__(
        self, actor: nn.Module, critic: str, gamma: float, lam: float, normalize_advantage: bool = True
    ) -> None:
        self.actor = PolicyFunction(actor)
        self._kl = actor.get_kl_divergence
        self.critic, self.gamma, self.lam, self.normalize = critic, gamma, lam, normalize_advantage

    def shaped_advantage(self, batch: Rollout, w: torch.Tensor) -> torch.Tensor:
        """The advantage the update ascends, ``[T, N]``, for weights ``w [T + 1, N, K]``."""
        if self.critic == "k-head":
            adv = shaped_gae(batch, w, self.gamma, self.lam)  # type: ignore[arg-type]
        else:
            adv = scalar_baseline_gae(batch, w, self.gamma, self.lam)
        return normalize(adv) if self.normalize else adv

    def inner_objective(
        self, params: dict[str, torch.Tensor], batch: Rollout, w: torch.Tensor
    ) -> torch.Tensor:
        """``G(theta, w)``: the surrogate of the shaped advantage (rsl-rl's PPO has no L2 term)."""
        return surrogate(self.actor, params, batch, self.shaped_advantage(batch, w))  # type: ignore[arg-type]

    def task_objective(self, params: dict[str, torch.Tensor], batch: Rollout) -> torch.Tensor:
        """``J(theta)``: the surrogate of the task advantage."""
        return surrogate(self.actor, params, batch, batch.task_advantages)  # type: ignore[arg-type]

    def policy_kl(self, params: dict[str, torch.Tensor], batch: Rollout) -> torch.Tensor:
        """Mean ``KL(pi_now || pi_params)`` over the batch (zero at ``params``; its Hessian is the Fisher)."""
        new = functional_call(self.actor, params, (batch.obs,))
        old = tuple(p.detach() for p in new)
        return self._kl(old, new).mean()
