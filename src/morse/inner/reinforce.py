"""REINFORCE with a K-head critic baseline (paper Sec. 4 and App. A.2, CartPole).

Per-component discounted returns (bootstrapped by the critic only where the rollout cut an episode), minus
the per-component value baseline, give ``A_k``. The policy ascends ``G = E[ratio * sum_k w_k A_k] -
(l2 / 2) ||theta||^2``; at the first step the ratio is 1 and this is the REINFORCE gradient.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from morse.inner.base import SurrogateObjectives
from morse.inner.policy import Actor, Critic
from morse.inner.storage import RolloutBatch, bootstrap_truncated, discounted_returns


@dataclass(frozen=True)
class ReinforceConfig:
    """REINFORCE settings.

    Attributes:
        lr: Actor learning rate (App. A.2: 1e-3).
        critic_lr: Critic learning rate.
        l2: L2 coefficient on the actor parameters inside ``G`` (App. A.2: 0.25 for CartPole).
        n_epochs: Gradient steps per batch. tab:hyperparameter gives 15 for CartPole; with our unclipped
            ratio surrogate, 15 (and 5) steps per batch made runs collapse after reaching success (measured on
            cartpole-mo, seed 0: 1.0 -> 0.0 within 10 epochs), so the default is 1: plain REINFORCE.
        gamma: Discount.
        bootstrap_truncation: At a time-limit truncation, add ``gamma * V_k(s_final)`` to each heuristic
            reward (:func:`morse.inner.storage.bootstrap_truncated`); off: a time limit is a terminal state.
        hidden: Hidden widths of actor and critic.
    """

    lr: float = 1e-3
    critic_lr: float = 1e-3
    l2: float = 0.25
    n_epochs: int = 1
    gamma: float = 0.99
    bootstrap_truncation: bool = True
    hidden: tuple[int, ...] = (64, 64)


class Reinforce(SurrogateObjectives):
    """The REINFORCE learner (implements :class:`morse.inner.base.Learner`)."""

    def __init__(
        self,
        obs_dim: int,
        action_space: gym.Space,
        k: int,
        config: ReinforceConfig,
        device: torch.device | str = "cpu",
    ) -> None:
        self.cfg = config
        self.obs_dim, self.action_space, self.k = obs_dim, action_space, k
        self.device = torch.device(device)
        # Built on the CPU (the same initial parameters on every device), then moved.
        self.actor = Actor(obs_dim, action_space, config.hidden).to(self.device)
        self.critic = Critic(obs_dim, k, config.hidden).to(self.device)
        self._make_optimizers()

    def _make_optimizers(self) -> None:
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=self.cfg.lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=self.cfg.critic_lr)

    def transform_obs(self, obs: torch.Tensor | np.ndarray, update: bool) -> torch.Tensor:
        """REINFORCE acts on raw observations (as a tensor on the learner's device)."""
        return torch.as_tensor(obs, device=self.device)

    @torch.no_grad()
    def prepare(self, batch: RolloutBatch) -> RolloutBatch:
        if self.cfg.bootstrap_truncation:
            batch.rewards = bootstrap_truncated(batch, self.critic, self.cfg.gamma)
        batch.values = self.critic(batch.obs)
        batch.last_values = self.critic(batch.last_obs)
        batch.returns = discounted_returns(batch.rewards, batch.dones, batch.last_values, self.cfg.gamma)
        batch.advantages = batch.returns - batch.values
        return batch

    def update(self, batch: RolloutBatch, w: torch.Tensor) -> dict[str, float]:
        w = w.detach()
        for _ in range(self.cfg.n_epochs):
            pg_objective = self.inner_objective(self.params(), batch, w)
            self.actor_opt.zero_grad(set_to_none=True)
            (-pg_objective).backward()
            self.actor_opt.step()
            v_loss = ((self.critic(batch.obs) - batch.returns) ** 2).mean()
            self.critic_opt.zero_grad(set_to_none=True)
            v_loss.backward()
            self.critic_opt.step()
        return {
            "train/pg_objective": float(pg_objective.detach()),
            "train/value_loss": float(v_loss.detach()),
        }

    def reset_policy(self) -> None:
        for m in self.actor.modules():
            if isinstance(m, torch.nn.Linear):
                m.reset_parameters()
        self.critic.reset_last_layer()
        self._make_optimizers()

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
