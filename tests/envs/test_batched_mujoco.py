"""The batched MuJoCo path gives exactly what env.step gives: obs, reward, flags and info, bit for bit."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from morse.envs.batched_mujoco import batched_or_none
from morse.inner.stepper import LocalEnvs

pytest.importorskip("mujoco")


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Walker2d-v5", "HalfCheetah-v5"])
def test_batched_steps_equal_env_step(env_id: str) -> None:
    """Random actions (some outside the box, so episodes fall and terminate) and a 60-step TimeLimit."""
    make = lambda: gym.make(env_id, max_episode_steps=60, disable_env_checker=True)  # noqa: E731
    n = 4
    fast, slow = LocalEnvs(make, n, env_id), LocalEnvs(make, n, env_id, batch=False)
    assert fast.batched is not None and slow.batched is None
    rng = np.random.default_rng(0)
    ends = 0
    try:
        for i in range(n):
            np.testing.assert_array_equal(fast.reset(i, seed=i)[0], slow.reset(i, seed=i)[0])
        nu = fast.action_space.shape[0]
        for t in range(200):
            acts = rng.uniform(-1.5, 1.5, size=(n, nu)).astype(np.float32)
            a, b = fast.step(acts), slow.step(list(acts))
            for i, ((o1, r1, t1, u1, f1), (o2, r2, t2, u2, f2)) in enumerate(zip(a, b, strict=True)):
                np.testing.assert_array_equal(o1, o2, err_msg=f"obs, env {i}, step {t}")
                assert (r1, t1, u1) == (r2, t2, u2), (i, t)
                assert f1.keys() == f2.keys() and all(f1[k] == f2[k] for k in f1), (i, t, f1, f2)
                if t1 or u1:
                    ends += 1
                    np.testing.assert_array_equal(fast.reset(i)[0], slow.reset(i)[0])
    finally:
        fast.close()
        slow.close()
    assert ends >= n  # episodes ended (by the time limit at least), so resets were exercised too


def test_unsupported_envs_are_stepped_one_by_one() -> None:
    assert batched_or_none([gym.make("CartPole-v1")]) is None
    wrapped = gym.wrappers.ClipReward(gym.make("Hopper-v5", disable_env_checker=True), -1.0, 1.0)
    assert batched_or_none([wrapped]) is None  # a wrapper that changes what step returns
    mixed = [
        gym.make("Hopper-v5", disable_env_checker=True),
        gym.make("Walker2d-v5", disable_env_checker=True),
    ]
    assert batched_or_none(mixed) is None
