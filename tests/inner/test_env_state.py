"""Which envs a checkpoint can save mid-episode: pickled envs round-trip their state; EzPickle ones do not."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.utils import EzPickle

from morse.inner.env_state import get_env_state, set_env_state


class _Counter(gym.Env):
    observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(1,))
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        return np.full(1, self.t, dtype=np.float32), 0.0, False, False, {}


class _EzCounter(_Counter, EzPickle):
    def __init__(self):
        EzPickle.__init__(self)


def test_a_plain_pickled_env_resumes_its_episode():
    env = gym.wrappers.TimeLimit(_Counter(), 50)
    env.reset(seed=0)
    for _ in range(7):
        env.step(0)
    state = get_env_state(env)
    assert state is not None and state["kind"] == "pickle"
    restored = set_env_state(gym.wrappers.TimeLimit(_Counter(), 50), state)
    assert restored.unwrapped.t == 7 and restored._elapsed_steps == 7


def test_an_ezpickle_env_is_not_saved_because_unpickling_would_rebuild_it_fresh():
    import pickle

    env = gym.wrappers.TimeLimit(_EzCounter(), 50)
    env.reset(seed=0)
    env.step(0)
    assert not hasattr(pickle.loads(pickle.dumps(env.unwrapped)), "t")  # what a pickle would restore
    assert get_env_state(env) is None  # so the caller restarts the episode instead
