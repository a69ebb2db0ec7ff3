"""A synthetic task of known success probability whose failures end early and whose successes run long."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from morse.tasks.task import Task

P_SUCCESS = 0.4
LONG = 40  # a success runs to the time limit


class CoinEnv(gym.Env):
    """At reset the episode's fate is drawn from the env's RNG: with probability ``P_SUCCESS`` it runs
    ``LONG`` steps (truncated by the TimeLimit), else it terminates after 2..12 steps. Actions do not matter
    to the fate; the observation is the step count / LONG."""

    observation_space = gym.spaces.Box(0.0, 2.0, shape=(1,), dtype=np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        win = self.np_random.random() < P_SUCCESS
        self.length = LONG + 1 if win else int(self.np_random.integers(2, 13))
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        return np.full(1, self.t / LONG, dtype=np.float32), 0.0, self.t >= self.length, False, {}


def coin_task(success=None, **defaults) -> Task:
    """``CoinEnv`` under a ``LONG``-step TimeLimit; success = survived to the limit (or ``success``)."""
    return Task(
        name="coin",
        make_env=lambda: gym.wrappers.TimeLimit(CoinEnv(), LONG),
        terms={"alive": lambda o, a, n, i: 1.0},
        success=success or (lambda ep: ep.truncated),
        defaults={"algo": "reinforce", **defaults},
    )


def binomial_halfwidth(p: float, n: int, z: float = 2.58) -> float:
    """Half-width of the (normal-approximation) 99 % binomial CI of a rate ``p`` over ``n`` trials."""
    return z * float(np.sqrt(p * (1 - p) / n))
