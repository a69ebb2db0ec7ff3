"""Actor and K-head critic networks, and the pure log-probability function the losses are built on."""

from __future__ import annotations

import math

import gymnasium as gym
import torch
from torch import nn
from torch.distributions import Categorical, Distribution, Normal
from torch.func import functional_call

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def mlp(in_dim: int, out_dim: int, hidden: tuple[int, ...], act: type[nn.Module] = nn.Tanh) -> nn.Sequential:
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), act()]
        d = h
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Categorical policy for Discrete actions, diagonal Gaussian (state-independent log-std) for Box.

    Args:
        obs_dim: Observation size.
        action_space: The env's action space.
        hidden: Hidden layer widths.
        log_std_init: Initial log standard deviation (Box only).
    """

    def __init__(
        self,
        obs_dim: int,
        action_space: gym.Space,
        hidden: tuple[int, ...] = (64, 64),
        log_std_init: float = 0.0,
    ) -> None:
        super().__init__()
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        out = int(action_space.n) if self.discrete else int(action_space.shape[0])
        self.net = mlp(obs_dim, out, hidden)
        if not self.discrete:
            self.log_std = nn.Parameter(torch.full((out,), float(log_std_init)))
        self.log_std_init = log_std_init

    def dist(self, obs: torch.Tensor) -> Distribution:
        out = self.net(obs)
        if self.discrete:
            return Categorical(logits=out, validate_args=False)
        return Normal(out, self.log_std.exp().expand_as(out), validate_args=False)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``log pi(a | s)``, shape ``obs.shape[:-1]``."""
        return self.log_prob_entropy(obs, actions)[0]

    def log_prob_entropy(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``log pi(a | s)`` and the policy's entropy at ``s``, both of shape ``obs.shape[:-1]``.

        The Gaussian case is written out (no Distribution object: this runs once per PPO minibatch).
        """
        out = self.net(obs)
        if self.discrete:
            d = Categorical(logits=out, validate_args=False)
            return d.log_prob(actions), d.entropy()
        log_std = self.log_std
        z = (actions - out) * torch.exp(-log_std)
        logp = -0.5 * (z * z).sum(-1) - log_std.sum() - out.shape[-1] * _HALF_LOG_2PI
        entropy = (log_std.sum() + out.shape[-1] * (0.5 + _HALF_LOG_2PI)).expand(logp.shape)
        return logp, entropy

    @torch.no_grad()
    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Actions and their log-probabilities for a batch of observations ``[N, obs_dim]``."""
        d = self.dist(obs)
        a = d.sample()
        lp = d.log_prob(a)
        return a, (lp if self.discrete else lp.sum(-1))

    @torch.no_grad()
    def mode(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic actions for a batch ``[N, obs_dim]``: the mean (Box, ``[N, act_dim]``) or the most
        probable action (Discrete, ``[N]``), as deployed and evaluated (SB3's ``deterministic=True``)."""
        out = self.net(obs)
        return out.argmax(-1) if self.discrete else out


def functional_log_prob(
    actor: Actor, params: dict[str, torch.Tensor], obs: torch.Tensor, actions: torch.Tensor
) -> torch.Tensor:
    """``log pi_params(a | s)`` with explicit parameters (for the hypergradient's second derivatives)."""
    return functional_call(actor, params, (obs, actions))


def orthogonal_init(net: nn.Sequential, out_gain: float) -> None:
    """Orthogonal weights (gain sqrt(2) for hidden layers, ``out_gain`` for the last), zero biases: the
    initialisation of SB3's and CleanRL's PPO."""
    linears = [m for m in net if isinstance(m, nn.Linear)]
    for i, m in enumerate(linears):
        nn.init.orthogonal_(m.weight, gain=out_gain if i == len(linears) - 1 else 2**0.5)
        nn.init.zeros_(m.bias)


class Critic(nn.Module):
    """One value head per reward component: ``V(s)`` of shape ``[..., K]``."""

    def __init__(self, obs_dim: int, k: int, hidden: tuple[int, ...] = (64, 64)) -> None:
        super().__init__()
        self.net = mlp(obs_dim, k, hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)

    def reset_last_layer(self) -> None:
        self.net[-1].reset_parameters()
