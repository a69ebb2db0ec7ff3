"""Stepping envs in a worker process or in Gymnasium's vector envs changes wall time only: the numbers are
the same as in-process."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from morse.inner.stepper import GymVectorEnvs, LocalEnvs, SplitEnvs, make_envs
from morse.tasks.task import TaskError
from morse.trainer.api import train


def test_split_steps_like_local():
    make = lambda: gym.make("CartPole-v1")  # noqa: E731
    local, split = LocalEnvs(make, 5, "cp"), SplitEnvs(make, 5, "cp")
    try:
        assert split.n_local == 2
        for i in range(5):
            np.testing.assert_array_equal(local.reset(i, seed=i)[0], split.reset(i, seed=i)[0])
        rng = np.random.default_rng(0)
        for _ in range(30):
            acts = [int(a) for a in rng.integers(0, 2, 5)]
            a, b = local.step(acts), split.step(acts)
            for (o1, r1, t1, u1, _), (o2, r2, t2, u2, _) in zip(a, b, strict=True):
                np.testing.assert_array_equal(o1, o2)
                assert (r1, t1, u1) == (r2, t2, u2)
            for i, res in enumerate(a):
                if res[2] or res[3]:
                    local.reset(i)
                    split.reset(i)
    finally:
        local.close()
        split.close()


def _lockstep(plain, other, n: int, seed: int, whole_info: bool) -> int:
    """Step two sets of ``n`` Hopper envs with the same random actions for 60 steps, resetting each env
    that ends; every observation, reward and flag must match, and the infos (whole, or ``x_position``).
    Returns the number of episode ends."""
    rng = np.random.default_rng(seed)
    ends = 0
    for _ in range(60):
        acts = rng.uniform(-1, 1, (n, 3))
        a, b = plain.step(acts), other.step(acts)
        for (o1, r1, t1, u1, i1), (o2, r2, t2, u2, i2) in zip(a, b, strict=True):
            np.testing.assert_array_equal(o1, o2)
            assert (r1, t1, u1) == (r2, t2, u2) and i1["x_position"] == i2["x_position"]
            assert i1 == i2 or not whole_info
        for i, res in enumerate(a):
            if res[2] or res[3]:
                ends += 1
                np.testing.assert_array_equal(plain.reset(i)[0], other.reset(i)[0])
    return ends


def test_split_mujoco_batches_both_halves_and_matches_one_by_one_stepping():
    make = lambda: gym.make("Hopper-v5", max_episode_steps=25)  # noqa: E731
    plain, split = LocalEnvs(make, 4, "hop", batch=False), SplitEnvs(make, 4, "hop")
    try:
        assert plain.batched is None and split.batched is not None  # the local half is batched
        for i in range(4):
            np.testing.assert_array_equal(plain.reset(i, seed=i)[0], split.reset(i, seed=i)[0])
        assert _lockstep(plain, split, 4, seed=1, whole_info=False) >= 4  # ends on both halves
    finally:
        plain.close()
        split.close()


def test_training_is_identical_with_an_env_worker():
    kw = dict(method="morse", total_steps=3_000, seed=3, eval_episodes=5, n_envs=4, explore_every=2)
    a = train("cartpole-mo", env_workers=0, **kw)
    b = train("cartpole-mo", env_workers=1, **kw)
    assert a.weights == b.weights
    assert a.success_rate == b.success_rate
    assert [r["success_rate"] for r in a.history] == [r["success_rate"] for r in b.history]


class _Broken(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        if int(action) == 1:
            raise RuntimeError("simulator exploded")
        return np.zeros(1, dtype=np.float32), 0.0, False, False, {}


@pytest.mark.parametrize("cls", [LocalEnvs, SplitEnvs])
def test_a_failing_env_is_named_and_the_others_keep_working(cls):
    envs = cls(_Broken, 4, "broken-task")
    try:
        with pytest.raises(
            TaskError, match=r"broken-task.*env 2: step raised RuntimeError: simulator exploded"
        ):
            envs.step([0, 0, 1, 0])
        with pytest.raises(TaskError, match=r"env 0: step raised"):
            envs.step([1, 0, 0, 0])
        assert len(envs.step([0, 0, 0, 0])) == 4  # still in sync after both failures
    finally:
        envs.close()


def test_bad_worker_counts_are_refused():
    with pytest.raises(ValueError, match="env_workers must be 0 or 1"):
        make_envs(_Broken, 4, "t", workers=2)
    with pytest.raises(ValueError, match="n_envs >= 2"):
        SplitEnvs(_Broken, 1, "t")


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_gymnasium_vector_envs_step_like_local(mode):
    """Gymnasium's Sync/AsyncVectorEnv (autoreset off, resets through reset_mask) give each env the calls
    LocalEnvs gives it: same observations, rewards, flags and infos, across falls and time-limit ends."""
    make = lambda: gym.make("Hopper-v5", max_episode_steps=25)  # noqa: E731
    plain, vec = LocalEnvs(make, 3, "hop", batch=False), GymVectorEnvs(make, 3, "hop", mode)
    try:
        assert vec.observation_space == plain.observation_space and vec.action_space == plain.action_space
        for i in range(3):
            (o1, i1), (o2, i2) = plain.reset(i, seed=10 + i), vec.reset(i, seed=10 + i)
            np.testing.assert_array_equal(o1, o2)
            assert i1 == i2
        assert _lockstep(plain, vec, 3, seed=2, whole_info=True) >= 3
    finally:
        plain.close()
        vec.close()


def test_training_is_identical_on_gymnasium_vector_envs():
    kw = dict(method="morse", total_steps=3_000, seed=3, eval_episodes=5, n_envs=4, explore_every=2)
    a = train("cartpole-mo", **kw)
    b = train("cartpole-mo", env_backend="gym-sync", **kw)
    assert a.weights == b.weights and a.success_rate == b.success_rate
    assert [r["success_rate"] for r in a.history] == [r["success_rate"] for r in b.history]


def test_a_failing_env_in_a_vector_env_is_named():
    envs = GymVectorEnvs(_Broken, 3, "broken-task", "sync")
    try:
        with pytest.raises(
            TaskError, match=r"broken-task.*sync vector env step raised RuntimeError: simulator"
        ):
            envs.step([0, 1, 0])
    finally:
        envs.close()


def test_bad_backends_are_refused():
    with pytest.raises(ValueError, match="env_backend must be one of local, gym-sync, gym-async, got 'gpu'"):
        make_envs(_Broken, 4, "t", backend="gpu")
    with pytest.raises(ValueError, match="env_workers=1 splits the 'local' backend only"):
        make_envs(_Broken, 4, "t", workers=1, backend="gym-sync")
    from morse.trainer.config import TrainConfig

    with pytest.raises(ValueError, match="env_backend must be one of"):
        TrainConfig(env_backend="vector")
