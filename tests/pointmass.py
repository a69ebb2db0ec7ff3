"""A 1-D point mass pushed for 20 steps: a multi-step continuous task whose success a policy learns within
a few PPO epochs (shared by tests that need the trainer mid-training)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from morse.tasks.task import Task
from morse.trainer.config import TrainConfig

STEPS = 20
GOAL = 0.8


class PointMassEnv(gym.Env):
    """``x += 0.1 a`` (``a`` in [-1, 1]); the observation is ``(x, t / STEPS)``; 20-step episodes."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.x, self.t = float(self.np_random.uniform(-0.1, 0.1)), 0
        return self._obs(), {}

    def _obs(self) -> np.ndarray:
        return np.array([self.x, self.t / STEPS], dtype=np.float32)

    def step(self, action):
        a = float(np.clip(np.asarray(action).reshape(-1)[0], -1.0, 1.0))
        self.x += 0.1 * a
        self.t += 1
        return self._obs(), 0.0, False, self.t >= STEPS, {"dx": 0.1 * a, "x": self.x}


def pointmass_task(bounds: tuple[float, float] = (0.0, 1.0)) -> Task:
    return Task(
        name="pointmass",
        make_env=PointMassEnv,
        terms={"forward": "dx", "ctrl": lambda o, a, n, i: -float(np.square(np.clip(a, -1, 1)).sum())},
        success=lambda ep: ep.length == STEPS and float(ep.infos[-1]["x"]) > GOAL,
        bounds=bounds,
        oracle={"task": 0.0, "forward": 1.0, "ctrl": 0.02},
        defaults={"algo": "ppo", "n_envs": 16, "n_steps": 40, "episode_steps": STEPS},
    )


def pointmass_midtraining_config(epochs: int) -> TrainConfig:
    """A constant-weight PPO run on the point mass, ``epochs`` epochs long, with a small actor: the
    hypergradient benchmarks take their batches from it mid-training."""
    return TrainConfig(
        task="pointmass",
        method="constant",
        algo="ppo",
        seed=1,
        n_envs=16,
        n_steps=40,
        total_steps=16 * 40 * epochs,
        eval_episodes=0,
        init_weights={"task": 0.5, "forward": 0.4, "ctrl": 0.04},
        learner={"hidden": [16], "batch_size": 160, "n_epochs": 4},
    )
