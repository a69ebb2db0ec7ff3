"""PPO with a K-head critic: one value head per reward component (paper Sec. 5.2, App. A.2).

Each head regresses its component's return *normalised* by a running per-head mean and standard
deviation, so every head weighs equally in the shared loss whatever the scale of its term (a term whose
episode sums are 1000x another's would otherwise own the trunk); values are de-normalised before GAE.
The policy ascends the GAE of the shaped reward ``w(s_t) . R_t`` with the baseline ``w(s) . V(s)``
(:func:`morse.inner.base.shaped_gae`), normalised over the whole batch (as rsl-rl does), which is exactly the
advantage inside ``G`` (``inner_objective``), so the hypergradient sees the update that is made.
The update itself is CleanRL's: clipped surrogate, optional clipped value loss, entropy bonus, KL and
clip-fraction logs, global gradient-norm clipping.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from morse.inner.base import SurrogateObjectives
from morse.inner.normalize import RunningNorm
from morse.inner.policy import Actor, Critic, orthogonal_init
from morse.inner.storage import RolloutBatch, bootstrap_truncated, gae


@dataclass(frozen=True)
class PPOConfig:
    """PPO settings; defaults are the paper's MuJoCo ones (App. A.2) and SB3's elsewhere.

    Attributes:
        lr: Adam learning rate of actor and critic (App. A.2: 3e-4).
        n_epochs: Passes over each batch (tab:hyperparameter: HalfCheetah 10, Hopper 10, Walker2d 20).
        batch_size: Minibatch size (App. A.2: 512).
        gamma: Discount.
        gae_lambda: GAE lambda.
        clip_range: PPO ratio clip.
        clip_range_vf: Value clip (None: no value clipping).
        vf_coef: Value loss coefficient (App. A.2: 0.5).
        ent_coef: Entropy coefficient (App. A.2: 0).
        max_grad_norm: Global gradient-norm clip (App. A.2: 1.0).
        normalize_advantage: Normalise the shaped advantage over the whole batch (in the update and in ``G``).
        normalize_obs: Running observation normalisation.
        normalize_returns: Regress each value head on its return normalised by running statistics.
        desired_kl: Adapt the learning rate to this KL between the rollout policy and the current one, as
            rsl-rl's "adaptive" schedule (paper App. A: the Isaac tasks): per minibatch, divided by 1.5 when
            the KL exceeds twice it, multiplied by 1.5 below half of it, kept in ``[1e-5, 1e-2]``; the KL is
            the minibatch's ``E[(r - 1) - log r]`` estimate (rsl-rl uses the Gaussians' closed form). None:
            the fixed ``lr``.
        bootstrap_truncation: At a time-limit truncation, add ``gamma * V_k(s_final)`` to each heuristic
            reward (:func:`morse.inner.storage.bootstrap_truncated`); off: a time limit is a terminal state.
        l2: L2 coefficient on the actor, applied by the update and inside ``G`` (0: none, as SB3 and
            CleanRL).
        hidden: Hidden widths of actor and critic.
        log_std_init: Initial log-std of the Gaussian policy.
    """

    lr: float = 3e-4
    n_epochs: int = 10
    batch_size: int = 512
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    clip_range_vf: float | None = None
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    max_grad_norm: float = 1.0
    normalize_advantage: bool = True
    normalize_obs: bool = True
    normalize_returns: bool = True
    bootstrap_truncation: bool = True
    desired_kl: float | None = None
    l2: float = 0.0
    hidden: tuple[int, ...] = (64, 64)
    log_std_init: float = 0.0


_STAT_NAMES = ("pg_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")


class PPO(SurrogateObjectives):
    """The PPO learner (implements :class:`morse.inner.base.Learner`)."""

    def __init__(
        self,
        obs_dim: int,
        action_space: gym.Space,
        k: int,
        config: PPOConfig,
        seed: int = 0,
        device: torch.device | str = "cpu",
    ) -> None:
        self.cfg = config
        self.k = k
        self.device = torch.device(device)
        # Built and initialised on the CPU (the same parameters on every device), then moved.
        self.actor = Actor(obs_dim, action_space, config.hidden, config.log_std_init)
        self.critic = Critic(obs_dim, k, config.hidden)
        self._init_networks()
        self.actor.to(self.device)
        self.critic.to(self.device)
        self.obs_norm = RunningNorm(obs_dim, device=self.device) if config.normalize_obs else None
        self.ret_norm = (
            RunningNorm(k, clip=float("inf"), device=self.device) if config.normalize_returns else None
        )
        self.gae_lambda = config.gae_lambda
        self.gen = torch.Generator().manual_seed(seed)
        self._make_optimizer()

    def _init_networks(self) -> None:
        orthogonal_init(self.actor.net, 0.01)
        orthogonal_init(self.critic.net, 1.0)
        if not self.actor.discrete:
            with torch.no_grad():
                self.actor.log_std.fill_(self.actor.log_std_init)

    def _make_optimizer(self) -> None:
        params = list(self.actor.parameters()) + list(self.critic.parameters())
        # fused: one kernel for all parameters (the same Adam, fewer Python-level ops per step).
        self.opt = torch.optim.Adam(params, lr=self.cfg.lr, eps=1e-5, fused=True)

    def transform_obs(self, obs: torch.Tensor | np.ndarray, update: bool) -> torch.Tensor:
        """Policy-space observations ``[N, obs_dim]`` on the learner's device (normalised); ``update`` folds
        them into the running statistics."""
        if self.obs_norm is None:
            return torch.as_tensor(obs, device=self.device)
        return self.obs_norm(obs, update=update)

    def _ret_stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-head ``(mean, std)`` of the returns, ``[K]`` each (``(0, 1)`` without return normalisation)."""
        if self.ret_norm is None:
            return torch.zeros(self.k, device=self.device), torch.ones(self.k, device=self.device)
        return self.ret_norm.mean.float(), self.ret_norm.std().float()

    def values(self, obs: torch.Tensor) -> torch.Tensor:
        """Per-component values in reward units, ``[..., K]`` (the critic's output de-normalised)."""
        mean, std = self._ret_stats()
        return self.critic(obs) * std + mean

    @torch.no_grad()
    def prepare(self, batch: RolloutBatch) -> RolloutBatch:
        if self.cfg.bootstrap_truncation:
            batch.rewards = bootstrap_truncated(batch, self.values, self.cfg.gamma)
        batch.values = self.values(batch.obs)
        batch.last_values = self.values(batch.last_obs)
        batch.advantages, batch.returns = gae(
            batch.rewards, batch.values, batch.dones, batch.last_values, self.cfg.gamma, self.cfg.gae_lambda
        )
        if self.ret_norm is not None:
            self.ret_norm.update(batch.returns.reshape(-1, self.k).double())
        return batch

    def update(self, batch: RolloutBatch, w: torch.Tensor) -> dict[str, float]:
        cfg = self.cfg
        n = batch.n_steps * batch.n_envs
        obs = batch.obs.reshape(n, -1)
        actions = batch.actions.reshape(n, *batch.actions.shape[2:])
        old_logp = batch.logp.reshape(n)
        adv_all = self.shaped_advantage(batch, w.detach()).reshape(n)
        # Value targets and old values in the critic's (normalised) units, with the updated statistics.
        mean, std = self._ret_stats()
        returns = ((batch.returns - mean) / std).reshape(n, self.k)
        old_values = ((batch.values - mean) / std).reshape(n, self.k)
        actor_params = list(self.actor.parameters())
        params = actor_params + list(self.critic.parameters())
        # G's L2 is on the per-env sum over T of the surrogate; the loss is a mean over steps: divide by T.
        l2_coef = 0.5 * cfg.l2 / batch.n_steps
        # Per-minibatch statistics stay tensors until the end (one conversion, not five per minibatch).
        stats: list[torch.Tensor] = []
        for _ in range(cfg.n_epochs):
            # Drawn on the CPU, so that every device sees the same minibatches.
            perm = torch.randperm(n, generator=self.gen).to(self.device)
            for start in range(0, n, cfg.batch_size):
                idx = perm[start : start + cfg.batch_size]
                logp, entropy = self.actor.log_prob_entropy(obs[idx], actions[idx])
                log_ratio = logp - old_logp[idx]
                ratio = log_ratio.exp()
                if cfg.desired_kl is not None:
                    self._adapt_lr(((ratio - 1) - log_ratio).mean())
                adv = adv_all[idx]
                pg_loss1 = -adv * ratio
                pg_loss2 = -adv * torch.clamp(ratio, 1 - cfg.clip_range, 1 + cfg.clip_range)
                pg_loss = torch.max(pg_loss1, pg_loss2).mean()
                values = self.critic(obs[idx])
                if cfg.clip_range_vf is None:
                    v_loss = ((values - returns[idx]) ** 2).mean()
                else:
                    v_clipped = old_values[idx] + (values - old_values[idx]).clamp(
                        -cfg.clip_range_vf, cfg.clip_range_vf
                    )
                    v_loss = torch.max((values - returns[idx]) ** 2, (v_clipped - returns[idx]) ** 2).mean()
                ent = entropy.mean()
                loss = pg_loss + cfg.vf_coef * v_loss - cfg.ent_coef * ent
                if l2_coef:
                    loss = loss + l2_coef * sum((p**2).sum() for p in actor_params)
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(params, cfg.max_grad_norm, foreach=True)
                self.opt.step()
                with torch.no_grad():
                    stats.append(
                        torch.stack(
                            [
                                pg_loss,
                                v_loss,
                                ent,
                                ((ratio - 1) - log_ratio).mean(),
                                ((ratio - 1).abs() > cfg.clip_range).float().mean(),
                            ]
                        ).detach()
                    )
        means = torch.stack(stats).double().mean(0).tolist()
        out = {f"train/{k}": v for k, v in zip(_STAT_NAMES, means, strict=True)}
        if cfg.desired_kl is not None:
            out["train/lr"] = self.lr
        return out

    @torch.no_grad()
    def _adapt_lr(self, kl: torch.Tensor) -> None:
        """rsl-rl's adaptive schedule: the learning rate follows ``cfg.desired_kl`` (:class:`PPOConfig`)."""
        target = float(self.cfg.desired_kl)
        group = self.opt.param_groups[0]
        kl_now = float(kl)
        if kl_now > 2.0 * target:
            group["lr"] = max(1e-5, group["lr"] / 1.5)
        elif 0.0 < kl_now < 0.5 * target:
            group["lr"] = min(1e-2, group["lr"] * 1.5)

    @property
    def lr(self) -> float:
        """The current learning rate (``cfg.lr`` unless ``desired_kl`` adapts it)."""
        return float(self.opt.param_groups[0]["lr"])

    def reset_policy(self) -> None:
        orthogonal_init(self.actor.net, 0.01)
        if not self.actor.discrete:
            with torch.no_grad():
                self.actor.log_std.fill_(self.actor.log_std_init)
        last = self.critic.net[-1]
        nn.init.orthogonal_(last.weight, gain=1.0)
        nn.init.zeros_(last.bias)
        self._make_optimizer()

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "opt": self.opt.state_dict(),
            "obs_norm": None if self.obs_norm is None else self.obs_norm.state_dict(),
            "ret_norm": None if self.ret_norm is None else self.ret_norm.state_dict(),
            "gen": self.gen.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.opt.load_state_dict(state["opt"])
        if self.obs_norm is not None:
            self.obs_norm.load_state_dict(state["obs_norm"])
        if self.ret_norm is not None:
            self.ret_norm.load_state_dict(state["ret_norm"])
        self.gen.set_state(state["gen"])
