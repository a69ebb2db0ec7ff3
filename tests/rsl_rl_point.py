"""A tiny torch rsl-rl VecEnv with known per-term rewards, laid out like an Isaac Lab / mjlab env.

N points in the plane, ``p += 0.1 * clip(a, -1, 1)``; 10-step episodes ending at the time limit; the
observation group ``"policy"`` is ``(x, y, t / 10)``. Its ``reward_manager`` mimics the managers'
bookkeeping: term values are the velocities ``forward = dx / dt`` and ``up = dy / dt`` (``dt = 0.1``),
``_step_reward[:, k] = value_k * weight_k`` (0 for a weight-0 term, whose value is never computed) and the
env's reward is ``sum_k value_k * weight_k * dt``. Seeded, and its full state can be saved and restored.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

STEPS = 10
DT = 0.1


@dataclass
class TermCfg:
    weight: float


class FakeRewardManager:
    """The attributes of Isaac Lab's / mjlab's RewardManager that MORSE reads."""

    def __init__(self, weights: dict[str, float], num_envs: int) -> None:
        self._term_names = list(weights)
        self._term_cfgs = [TermCfg(w) for w in weights.values()]
        self._step_reward = torch.zeros(num_envs, len(weights))


class PointVecEnv(VecEnv):
    """See the module docstring.

    Args:
        num_envs: Parallel points.
        seed: Seeds the start positions.
        weights: The reward manager's term weights (``forward``, ``up`` and optionally ``idle``, whose value
            is always 0).
    """

    def __init__(self, num_envs: int = 16, seed: int = 0, weights: dict[str, float] | None = None) -> None:
        self.num_envs, self.num_actions = num_envs, 2
        self.max_episode_length = STEPS
        self.device = "cpu"
        self.cfg = {}
        self.step_dt = DT
        self.reward_manager = FakeRewardManager(weights or {"forward": 1.0, "up": 1.0}, num_envs)
        self.gen = torch.Generator().manual_seed(seed)
        self.pos = torch.zeros(num_envs, 2)
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long)
        self.last_terms = torch.zeros(num_envs, 2)  # the raw (forward, up) velocities of the last step
        self._reset(torch.ones(num_envs, dtype=torch.bool))

    @property
    def unwrapped(self) -> PointVecEnv:
        return self

    def _reset(self, mask: torch.Tensor) -> None:
        start = (torch.rand(self.num_envs, 2, generator=self.gen) - 0.5) * 0.1
        self.pos[mask] = start[mask]
        self.episode_length_buf[mask] = 0

    def get_observations(self) -> TensorDict:
        t = self.episode_length_buf.float().unsqueeze(1) / STEPS
        return TensorDict({"policy": torch.cat([self.pos, t], 1)}, batch_size=[self.num_envs])

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        delta = 0.1 * actions.clamp(-1.0, 1.0)
        self.pos += delta
        self.episode_length_buf += 1
        values = {"forward": delta[:, 0] / DT, "up": delta[:, 1] / DT, "idle": torch.zeros(self.num_envs)}
        self.last_terms = torch.stack([values["forward"], values["up"]], 1)
        rm = self.reward_manager
        reward = torch.zeros(self.num_envs)
        for k, (name, cfg) in enumerate(zip(rm._term_names, rm._term_cfgs, strict=True)):
            if cfg.weight == 0.0:
                rm._step_reward[:, k] = 0.0
                continue
            value = values[name] * cfg.weight * DT
            reward += value
            rm._step_reward[:, k] = value / DT
        time_outs = self.episode_length_buf >= STEPS
        self._reset(time_outs)
        extras = {"time_outs": time_outs, "log": {}}
        return self.get_observations(), reward, time_outs.long(), extras

    def state_dict(self) -> dict:
        return {"gen": self.gen.get_state(), "pos": self.pos.clone(), "len": self.episode_length_buf.clone()}

    def load_state_dict(self, s: dict) -> None:
        self.gen.set_state(s["gen"])
        self.pos.copy_(s["pos"])
        self.episode_length_buf.copy_(s["len"])


class SummedRewardEnv(VecEnv):
    """A MorseVecEnv whose reward is ``c . extras["reward_terms"]``: plain rsl-rl PPO's reference task."""

    def __init__(self, env: VecEnv, c: torch.Tensor) -> None:
        self.env, self.c = env, c
        self.num_envs, self.num_actions, self.device = env.num_envs, env.num_actions, env.device
        self.max_episode_length, self.cfg = env.max_episode_length, env.cfg
        self.episode_length_buf = env.episode_length_buf

    def get_observations(self) -> TensorDict:
        return self.env.get_observations()

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        obs, _, dones, extras = self.env.step(actions)
        return obs, (self.c * extras["reward_terms"]).sum(-1), dones, extras
