"""A pure-torch VecEnv test double: the 1-D point mass of ``tests/pointmass.py``, N of them as one tensor on
any device, computing its two terms and its success itself (the non-Gymnasium path of the trainer)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from morse.tasks.task import Task
from morse.tasks.vec_env import EpisodeSums, VecEnv, VecStep

STEPS = 20
GOAL = 0.8
TERMS = ("forward", "ctrl")


class VecPointMass(VecEnv):
    """``x += 0.1 a`` (``a`` clipped to [-1, 1]); obs ``(x, t / STEPS)``; 20-step episodes (truncated);
    terms ``forward = 0.1 a`` and ``ctrl = -a^2``; success: ``x > GOAL`` at the end."""

    def __init__(self, num_envs: int, seed: int, device: str = "cpu") -> None:
        self.num_envs, self.obs_dim, self.device = num_envs, 2, torch.device(device)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.max_episode_steps, self.term_names = STEPS, TERMS
        self.gen = torch.Generator(device=self.device).manual_seed(seed)
        self.x = torch.zeros(num_envs, device=self.device)
        self.t = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.sums = EpisodeSums(num_envs, len(TERMS), self.device)

    def _obs(self) -> torch.Tensor:
        return torch.stack([self.x, self.t.float() / STEPS], -1)

    def _start(self, ids: torch.Tensor) -> None:
        self.x[ids] = (torch.rand(len(ids), generator=self.gen, device=self.device) - 0.5) * 0.2
        self.t[ids] = 0

    def reset(self, seeds: Sequence[int], env_ids: Sequence[int] | None = None) -> torch.Tensor:
        ids = (
            torch.arange(self.num_envs)
            if env_ids is None
            else torch.as_tensor(list(env_ids), dtype=torch.long)
        )
        self.gen.manual_seed(int(np.random.SeedSequence([int(s) for s in seeds]).generate_state(1)[0]))
        self._start(ids.to(self.device))
        self.sums.restart(ids.to(self.device))
        return self._obs()

    def step(self, actions: torch.Tensor) -> VecStep:
        a = actions.reshape(self.num_envs, -1)[:, 0].clamp(-1.0, 1.0)
        self.x = self.x + 0.1 * a
        self.t = self.t + 1
        terms = torch.stack([0.1 * a, -(a**2)], -1)
        truncated = self.t >= STEPS
        terminated = torch.zeros_like(truncated)
        final = self._obs()
        success = truncated & (self.x > GOAL)
        length, sums = self.sums.add(terms, truncated)
        self._start(truncated.nonzero().reshape(-1))
        return VecStep(self._obs(), final, terms, terminated, truncated, success, length, sums)

    def state_dict(self) -> dict[str, Any]:
        return {
            "x": self.x.clone(),
            "t": self.t.clone(),
            "gen": self.gen.get_state(),
            "sums": self.sums.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.x, self.t = state["x"].to(self.device), state["t"].to(self.device)
        self.gen.set_state(state["gen"])
        self.sums.load_state_dict(state["sums"])


def vec_pointmass_task(bounds: tuple[float, float] = (0.0, 1.0)) -> Task:
    return Task(
        name="vec-pointmass",
        terms=TERMS,
        bounds=bounds,
        oracle={"task": 0.0, "forward": 1.0, "ctrl": 0.02},
        defaults={"algo": "ppo", "n_envs": 16, "n_steps": 40},
        make_vec_env=VecPointMass,
    )
