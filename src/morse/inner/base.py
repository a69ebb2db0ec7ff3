"""The learner protocol: what the outer loop needs from any inner RL algorithm.

A learner owns an actor and a K-head critic. Besides acting and updating, it exposes its objectives as pure
functions of explicit actor parameters, so the hypergradient composes ``torch.autograd.grad`` calls on them:

* ``inner_objective(params, batch, w)`` is ``G(theta, phi)``: the importance-ratio surrogate of the shaped
  advantage ``sum_k w_k(s) A_k`` minus the L2 penalty; its Hessian at ``theta_old`` is exact for one-step
  problems.
* ``task_objective(params, batch)`` is ``J(theta)``: the same surrogate on the task component's advantage.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch

from morse.inner.policy import Actor, Critic, functional_log_prob
from morse.inner.storage import RolloutBatch


class Learner(Protocol):
    actor: Actor
    critic: Critic

    def transform_obs(self, obs: np.ndarray, update: bool) -> np.ndarray:
        """Raw observations ``[N, obs_dim]`` to the policy's input (e.g. running normalisation)."""

    def act(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample actions and log-probs for ``obs [N, obs_dim]``."""

    def prepare(self, batch: RolloutBatch) -> RolloutBatch:
        """Fill values, per-component advantages and returns."""

    def update(self, batch: RolloutBatch, w: torch.Tensor) -> dict[str, float]:
        """Inner RL update on a prepared batch with (detached) weights ``w [T, N, K]``."""

    def inner_objective(
        self, params: dict[str, torch.Tensor], batch: RolloutBatch, w: torch.Tensor
    ) -> torch.Tensor:
        """``G(theta, phi)``."""

    def task_objective(self, params: dict[str, torch.Tensor], batch: RolloutBatch) -> torch.Tensor:
        """``J(theta)``."""

    def reset_policy(self) -> None:
        """Reset the whole actor and the critic's last layer (and their optimiser state)."""

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def surrogate(
    actor: Actor, params: dict[str, torch.Tensor], batch: RolloutBatch, adv: torch.Tensor
) -> torch.Tensor:
    """Importance-ratio surrogate of the return: ``sum_t pi_theta / pi_old * adv`` averaged over envs.

    Summing over the ``T`` steps of each env's rollout (rather than averaging over steps) puts the policy
    term on the scale of a return, so the L2 penalty in ``G`` regularises rather than dominates.

    Args:
        adv: Advantages, shape ``[T, N]``.
    """
    logp = functional_log_prob(actor, params, batch.obs, batch.actions)
    return (torch.exp(logp - batch.logp) * adv).sum(0).mean()


def l2(params: dict[str, torch.Tensor]) -> torch.Tensor:
    return sum((p**2).sum() for p in params.values())


def shaped_advantage(batch: RolloutBatch, w: torch.Tensor) -> torch.Tensor:
    """``sum_k w_k(s_t) A_k,t``, shape ``[T, N]`` (differentiable in ``w``; exact for constant weights)."""
    return (batch.advantages * w).sum(-1)


class SurrogateObjectives:
    """``G`` and ``J`` of the learner protocol for learners with ``self.actor`` and ``self.cfg.l2``.

    Both REINFORCE and PPO expose the same pure objectives to the outer loop; only their inner updates
    differ.
    """

    actor: Actor
    cfg: Any

    def act(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.actor.sample(obs)

    def params(self) -> dict[str, torch.Tensor]:
        return dict(self.actor.named_parameters())

    def inner_objective(
        self, params: dict[str, torch.Tensor], batch: RolloutBatch, w: torch.Tensor
    ) -> torch.Tensor:
        """``G = surrogate(sum_k w_k A_k) - (l2 / 2) ||theta||^2``."""
        return surrogate(self.actor, params, batch, shaped_advantage(batch, w)) - 0.5 * self.cfg.l2 * l2(
            params
        )

    def task_objective(self, params: dict[str, torch.Tensor], batch: RolloutBatch) -> torch.Tensor:
        """``J = surrogate(A_task)``."""
        return surrogate(self.actor, params, batch, batch.advantages[..., 0])
