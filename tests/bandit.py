"""A one-step bandit task whose success is known in closed form (shared by the tests)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from morse.tasks.task import Task

# Reward table of the bandit: arm -> (a, b) heuristic term values.
BANDIT_TERMS = np.array([[1.0, 0.0], [0.0, 1.0], [0.3, 0.3]])
BANDIT_SUCCESS_ARM = 2


class BanditEnv(gym.Env):
    """One step per episode; the observation is a constant 1; the action picks an arm."""

    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    action_space = gym.spaces.Discrete(3)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return np.ones(1, dtype=np.float32), {}

    def step(self, action):
        a = int(action)
        return np.ones(1, dtype=np.float32), 0.0, True, False, {"arm": a, "b": float(BANDIT_TERMS[a, 1])}


def bandit_task(bounds: tuple[float, float] = (0.0, 1.0), **overrides) -> Task:
    kw = dict(
        name="bandit",
        make_env=BanditEnv,
        terms={"a": lambda o, a, n, i: float(BANDIT_TERMS[int(a), 0]), "b": "b"},
        success=lambda ep: int(ep.actions[-1]) == BANDIT_SUCCESS_ARM,
        bounds=bounds,
        oracle={"task": 1.0, "a": 0.0, "b": 0.0},
        defaults={"algo": "reinforce", "n_envs": 8, "n_steps": 8, "episode_steps": 1},
    )
    kw.update(overrides)
    return Task(**kw)
