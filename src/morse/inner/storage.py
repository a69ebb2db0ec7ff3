"""Typed rollout containers. Rewards are kept per component, ``[T, N, K]``, never only their sum."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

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

    def to(self, device: torch.device | str) -> RolloutBatch:
        """A copy with every tensor on ``device``."""
        moved = {f.name: getattr(self, f.name) for f in fields(self)}
        return RolloutBatch(**{k: v if v is None else v.to(device) for k, v in moved.items()})

    @property
    def weight_obs(self) -> torch.Tensor:
        """``obs`` followed by ``last_obs``, ``[T + 1, N, obs_dim]``: where the shaped advantage needs
        ``w(s)`` (:func:`morse.inner.base.shaped_gae`)."""
        return torch.cat([self.obs, self.last_obs.unsqueeze(0)], 0)


class RolloutBuffer:
    """One rollout being collected, ``T`` steps of ``N`` envs with ``K`` reward components, on one device;
    :meth:`batch` turns it into a :class:`RolloutBatch`.

    Each step's tensors are kept as they come (the VecEnv hands over new tensors at every step) and stacked
    once at the end: a step costs no device work. Besides the batch it keeps what the runner needs once the
    rollout is over: which episodes ended (with their success, length and term sums, for the logs and ``P``)
    and the final observations of the time-limit truncations (for bootstrapping).
    """

    def __init__(self) -> None:
        self.obs: list[torch.Tensor] = []
        self.actions: list[torch.Tensor] = []
        self.logp: list[torch.Tensor] = []
        self.steps: list[Any] = []

    def add(self, obs: torch.Tensor, actions: torch.Tensor, logp: torch.Tensor, step: Any) -> None:
        """One step: the policy-space ``obs [N, D]``, its ``actions`` and ``logp [N]``, and the env's
        :class:`~morse.tasks.vec_env.VecStep`."""
        self.obs.append(obs)
        self.actions.append(actions)
        self.logp.append(logp)
        self.steps.append(step)

    def _stack(self, name: str) -> torch.Tensor:
        return torch.stack([getattr(s, name) for s in self.steps])

    def finished(self) -> tuple[list[tuple[int, int]], list[bool], list[int], list[list[float]]]:
        """The episodes that ended, in finish order (step, then env): ``(t, env)``, success, length and
        per-term sums of each (one transfer from the device)."""
        idx = (self._stack("terminated") | self._stack("truncated")).nonzero()
        t, i = idx[:, 0], idx[:, 1]
        return (
            [tuple(x) for x in idx.tolist()],
            self._stack("success")[t, i].tolist(),
            self._stack("length")[t, i].tolist(),
            self._stack("term_sums")[t, i].tolist(),
        )

    def batch(
        self, last_obs: torch.Tensor, transform: Callable[[torch.Tensor, bool], torch.Tensor]
    ) -> RolloutBatch:
        """The rollout as a batch; ``transform`` (frozen) maps the truncated episodes' final observations to
        policy space as ``last_obs`` already is."""
        terminated, truncated = self._stack("terminated"), self._stack("truncated")
        done = terminated | truncated
        terms = self._stack("terms").to(torch.float32)
        # R_task: 1 on the last step of a successful episode.
        task = (self._stack("success") & done).to(terms.dtype).unsqueeze(-1)
        idx = (truncated & ~terminated).nonzero()
        final = self._stack("final_obs")[idx[:, 0], idx[:, 1]]
        if idx.shape[0]:
            final = transform(final, False)
        return RolloutBatch(
            obs=torch.stack(self.obs),
            actions=torch.stack(self.actions),
            logp=torch.stack(self.logp),
            rewards=torch.cat([task, terms], -1),
            dones=done.to(torch.float32),
            last_obs=last_obs,
            truncated_index=idx,
            truncated_obs=final.to(torch.float32),
        )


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
