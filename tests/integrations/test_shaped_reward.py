"""``morse.ShapedReward``: the reward is the weighted sum of the task's terms plus the task weight on the last
step of a successful episode, computed as the runner computes the components it trains on."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import morse
from morse.inner.runner import TaskRunner
from morse.tasks.task import Task, TaskError

EP_LEN = 4


class WalkEnv(gym.Env):
    """Deterministic 1-D walk: ``x += a`` (a clipped to [-1, 1] by the caller); truncates after EP_LEN steps;
    ``info["speed"] = |a|``."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.x, self.t = 0.0, 0
        return np.array([self.x], dtype=np.float32), {}

    def step(self, action):
        a = float(np.asarray(action).reshape(-1)[0])
        self.x += a
        self.t += 1
        obs = np.array([self.x], dtype=np.float32)
        return obs, 123.0, False, self.t >= EP_LEN, {"speed": abs(a)}


def walk_task() -> Task:
    return Task(
        name="walk",
        make_env=WalkEnv,
        terms={
            "progress": lambda o, a, n, i: float(n[0] - o[0]),
            "effort": lambda o, a, n, i: -float(np.asarray(a) @ np.asarray(a)),
            "speed": "speed",
        },
        success=lambda ep: float(ep.next_obs[0]) >= 2.0,
        bounds=(-1.0, 1.0),
    )


WEIGHTS = {"task": 0.7, "progress": 0.5, "effort": 0.25, "speed": -0.1}


def _episode(env: gym.Env, actions: list[float]) -> list[tuple[float, bool, bool, dict]]:
    env.reset(seed=0)
    return [env.step(np.array([a], dtype=np.float32))[1:] for a in actions]


def _hand_reward(a: float) -> float:
    a = float(np.clip(a, -1, 1))
    return WEIGHTS["progress"] * a + WEIGHTS["effort"] * -(a * a) + WEIGHTS["speed"] * abs(a)


def test_reward_is_weighted_terms_plus_task_on_successful_last_step():
    env = morse.ShapedReward(WalkEnv(), walk_task(), WEIGHTS)
    actions = [0.5, 1.0, 0.25, 0.5]  # ends at x = 2.25: success
    steps = _episode(env, actions)
    for k, (a, (r, term, trunc, info)) in enumerate(zip(actions, steps, strict=True)):
        last = k == EP_LEN - 1
        assert r == pytest.approx(_hand_reward(a) + (WEIGHTS["task"] if last else 0.0))
        assert set(info["morse_terms"]) == {"progress", "effort", "speed"}
        assert info["morse_terms"]["effort"] == pytest.approx(-(a * a))
        assert info["morse_env_reward"] == 123.0 and info["speed"] == pytest.approx(a)
        assert ("morse_success" in info) == last and trunc == last and not term
    assert steps[-1][3]["morse_success"] is True


def test_failed_episode_gets_no_task_reward_and_actions_are_clipped():
    env = morse.ShapedReward(WalkEnv(), walk_task(), WEIGHTS)
    actions = [3.0, -0.5, 0.0, 0.25]  # 3.0 is applied as 1.0: ends at x = 0.75
    steps = _episode(env, actions)
    assert [r for r, *_ in steps] == pytest.approx([_hand_reward(a) for a in actions])
    assert steps[0][3]["morse_terms"]["effort"] == pytest.approx(-1.0)  # the term saw the clipped action
    assert steps[-1][3]["morse_success"] is False
    with pytest.raises(TaskError, match="before reset"):
        env.step(np.zeros(1, dtype=np.float32))  # the episode ended


def test_an_env_reward_term_is_the_wrapped_envs_reward():
    task = Task(
        name="walk-paid",
        make_env=WalkEnv,
        terms={"progress": lambda o, a, n, i: float(n[0] - o[0]), "env": morse.ENV_REWARD},
        success=lambda ep: False,
    )
    env = morse.ShapedReward(task.make_env(), task, {"progress": 0.5, "env": 0.01})
    steps = _episode(env, [0.5, 1.0])
    for (reward, _, _, info), a in zip(steps, [0.5, 1.0], strict=True):
        assert info["morse_terms"]["env"] == info[morse.ENV_REWARD] == 123.0
        assert reward == pytest.approx(0.5 * a + 0.01 * 123.0)


def test_missing_weights_are_zero():
    env = morse.ShapedReward(WalkEnv(), walk_task(), {"speed": 1.0})
    steps = _episode(env, [1.0, 1.0, 1.0, 1.0])  # success, but task weight 0
    assert [r for r, *_ in steps] == pytest.approx([1.0] * EP_LEN)
    assert env.weights == {"task": 0.0, "progress": 0.0, "effort": 0.0, "speed": 1.0}


@pytest.mark.parametrize(
    ("weights", "match"),
    [
        ({"progres": 1.0}, r"unknown weight names \['progres'\].*valid names: \['task', 'progress'"),
        ({"speed": float("nan")}, "weight 'speed' is nan"),
        ({"speed": "fast"}, "weight 'speed' is not a number"),
        ([1.0, 2.0], "weights must be a mapping"),
    ],
)
def test_bad_weights_name_the_culprit(weights, match):
    with pytest.raises(TaskError, match=match):
        morse.ShapedReward(WalkEnv(), walk_task(), weights)


def test_failing_term_names_term_and_step():
    task = walk_task()
    task.terms["progress"] = lambda o, a, n, i: 1 / 0
    env = morse.ShapedReward(WalkEnv(), task, WEIGHTS)
    env.reset()
    with pytest.raises(TaskError, match=r"term 'progress' raised ZeroDivisionError.*step 0 of episode 0"):
        env.step(np.zeros(1, dtype=np.float32))


def test_matches_the_runner_components():
    """The wrapper's terms and success equal the reward components TaskRunner stores for the same actions."""
    task = walk_task()
    actions = np.array([0.5, 2.0, -0.25, 0.75], dtype=np.float32)  # 2.0 -> 1.0: x = 2.0, success
    runner = TaskRunner(task, n_envs=1, seed=0)
    step = iter(actions)

    def policy(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.tensor([[next(step)]]), torch.zeros(1)

    try:
        batch, records = runner.collect(policy, EP_LEN, epoch=0)
    finally:
        runner.close()
    env = morse.ShapedReward(WalkEnv(), task, WEIGHTS)
    steps = _episode(env, list(actions))
    names = task.term_names
    for t, (r, _, _, info) in enumerate(steps):
        comp = batch.rewards[t, 0].double().numpy()
        assert [info["morse_terms"][n] for n in names] == pytest.approx(comp[1:].tolist(), abs=1e-6)
        w = np.array([WEIGHTS[n] for n in task.weight_names])
        assert r == pytest.approx(float(w @ comp), abs=1e-6)
    assert records[0].success and steps[-1][3]["morse_success"]


def test_pendulum_oracle_reward_is_pendulums_reward():
    task = morse.make_task("pendulum-mo")
    env = morse.ShapedReward(task.make_env(), task, task.oracle)
    env.reset(seed=3)
    env.action_space.seed(3)
    for _ in range(50):
        _, r, *_, info = env.step(env.action_space.sample())
        assert r == pytest.approx(info["morse_env_reward"], abs=1e-4)


def test_cartpole_balance_terms_and_discrete_actions():
    task = morse.make_task("cartpole-balance")
    env = morse.ShapedReward(task.make_env(), task, task.oracle)
    env.reset(seed=0)
    nxt, r, _, _, info = env.step(np.int64(1))
    assert r == pytest.approx(1.0 - nxt[2] ** 2 - 0.1 * nxt[0] ** 2, abs=1e-6)
    assert info["morse_terms"]["alive"] == 1.0


def test_classic_control_success_tests():
    from morse.envs.classic_control import EPISODE_STEPS, cartpole_success, pendulum_success

    def ep(obs: np.ndarray, nxt: np.ndarray, terminated: bool = False) -> morse.Episode:
        n = len(obs)
        return morse.Episode(obs, np.zeros((n, 1)), nxt, [{}] * n, {}, terminated, not terminated)

    up = np.tile([1.0, 0.0, 0.0], (EPISODE_STEPS, 1))
    assert pendulum_success(ep(up, up[-1]))
    tilted = up.copy()
    tilted[-30] = [np.cos(0.15), np.sin(0.15), 0.0]  # 0.15 rad off upright inside the last 100 states
    assert not pendulum_success(ep(tilted, up[-1]))
    early = up.copy()
    early[:100] = [-1.0, 0.0, 0.0]  # hanging for the first half does not matter
    assert pendulum_success(ep(early, up[-1]))
    assert not pendulum_success(ep(up[:150], up[-1]))
    centred = np.zeros((EPISODE_STEPS, 4))
    assert cartpole_success(ep(centred, centred[-1]))
    assert not cartpole_success(ep(centred, np.array([0.6, 0, 0, 0])))
    assert not cartpole_success(ep(centred[:50], centred[-1], terminated=True))
