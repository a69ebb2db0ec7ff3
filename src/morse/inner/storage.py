"""Typed rollout containers. Rewards are kept per component, ``[T, N, K]``, never only their sum."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch


@dataclass
class RolloutBatch:
    """``T`` steps from ``N`` parallel envs.

    Attributes:
        obs: Observations before each step, ``[T, N, obs_dim]``.
        actions: Actions taken (as sampled, before any clipping to the env's box), ``[T, N, *act_shape]``.
        logp: Log-probabilities of those actions under the behaviour policy, ``[T, N]``.
        rewards: Reward components ``(R_task, R_h1..R_hn)``, ``[T, N, K]``.
        dones: 1 where an episode ended at this step (terminated or hit its time limit), ``[T, N]``.
        last_obs: Observation after the last step, ``[N, obs_dim]`` (bootstrap state of the cut episodes).
        values: Critic's per-component values at ``obs``, ``[T, N, K]`` (filled by the learner).
        last_values: Values at ``last_obs``, ``[N, K]`` (filled by the learner).
        advantages: Per-component advantages, ``[T, N, K]`` (filled by the learner).
        returns: Per-component value targets, ``[T, N, K]`` (filled by the learner).
        truncated_index: ``(t, env)`` of the steps where an episode hit its time limit without
            terminating, ``[M, 2]``.
        truncated_obs: Those episodes' final observations (policy space), ``[M, obs_dim]``.
    """

    obs: torch.Tensor
    actions: torch.Tensor
    logp: torch.Tensor
    rewards: torch.Tensor
    dones: torch.Tensor
    last_obs: torch.Tensor
    values: torch.Tensor | None = None
    last_values: torch.Tensor | None = None
    advantages: torch.Tensor | None = None
    returns: torch.Tensor | None = None
    truncated_index: torch.Tensor = field(default_factory=lambda: torch.zeros(0, 2, dtype=torch.long))
    truncated_obs: torch.Tensor | None = None

    @property
    def n_steps(self) -> int:
        return self.obs.shape[0]

    @property
    def n_envs(self) -> int:
        return self.obs.shape[1]

    @property
    def k(self) -> int:
        return self.rewards.shape[-1]

    @property
    def weight_obs(self) -> torch.Tensor:
        """``obs`` followed by ``last_obs``, ``[T + 1, N, obs_dim]``: where the shaped advantage needs
        ``w(s)`` (:func:`morse.inner.base.shaped_gae`)."""
        return torch.cat([self.obs, self.last_obs.unsqueeze(0)], 0)


@dataclass
class EpisodeRecord:
    """Summary of one finished episode (what the trainer logs and the trigger reads)."""

    success: bool
    length: int
    term_sums: dict[str, float] = field(default_factory=dict)


def bootstrap_truncated(
    batch: RolloutBatch, values: Callable[[torch.Tensor], torch.Tensor], gamma: float
) -> torch.Tensor:
    """Rewards with ``gamma * V_k(s_final)`` added to each heuristic component at the steps where an
    episode hit its time limit without terminating (SB3's and rsl-rl's time-out bootstrapping), ``[T, N, K]``.

    A time limit ends the episode, not the task the dense terms describe, so their returns go on past it.
    The task component (index 0) is left as it is: success is judged once per episode, at its end.

    Args:
        batch: The rollout; ``truncated_index`` ``[M, 2]`` and ``truncated_obs`` ``[M, obs_dim]``.
        values: ``obs [M, obs_dim] -> [M, K]``, values in reward units.
        gamma: Discount.

    Returns:
        A new rewards tensor (``batch.rewards`` itself when nothing was truncated).
    """
    if batch.truncated_obs is None or batch.truncated_index.shape[0] == 0:
        return batch.rewards
    t, i = batch.truncated_index[:, 0], batch.truncated_index[:, 1]
    rewards = batch.rewards.clone()
    v = values(batch.truncated_obs)
    rewards[t, i, 1:] += gamma * v[:, 1:]
    return rewards


def discounted_returns(
    rewards: torch.Tensor, dones: torch.Tensor, last_values: torch.Tensor, gamma: float
) -> torch.Tensor:
    """Per-component discounted returns, bootstrapped with ``last_values`` where the rollout cut an episode.

    Args:
        rewards: ``[T, N, K]``.
        dones: ``[T, N]``; no bootstrapping across an episode end.
        last_values: ``[N, K]``.
        gamma: Discount.

    Returns:
        Returns, ``[T, N, K]``.
    """
    out = torch.empty_like(rewards)
    nxt = last_values
    for t in range(rewards.shape[0] - 1, -1, -1):
        nxt = rewards[t] + gamma * (1.0 - dones[t]).unsqueeze(-1) * nxt
        out[t] = nxt
    return out


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    last_values: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-component generalised advantage estimation (one GAE per reward component).

    Args:
        rewards: ``[T, N, K]``.
        values: ``[T, N, K]``.
        dones: ``[T, N]``.
        last_values: ``[N, K]``.
        gamma: Discount.
        lam: GAE lambda.

    Returns:
        ``(advantages, returns)``, each ``[T, N, K]``.
    """
    adv = torch.empty_like(rewards)
    last = torch.zeros_like(last_values)
    next_v = last_values
    for t in range(rewards.shape[0] - 1, -1, -1):
        nonterm = (1.0 - dones[t]).unsqueeze(-1)
        delta = rewards[t] + gamma * nonterm * next_v - values[t]
        last = delta + gamma * lam * nonterm * last
        adv[t] = last
        next_v = values[t]
    return adv, adv + values


def to_numpy(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy()
