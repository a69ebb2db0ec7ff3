"""PPO learns tiny problems (discrete and continuous) through the full trainer, and resumes exactly."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from tests.bandit import bandit_task

from morse.tasks.task import Task
from morse.trainer.api import run_training, train
from morse.trainer.config import TrainConfig


class Target(gym.Env):
    """One step: the action a in [-1, 1] scores -(a - 0.5)^2; success when |a - 0.5| < 0.2."""

    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.np_random.uniform(-1, 1, size=2).astype(np.float32), {}

    def step(self, action):
        a = float(np.asarray(action).reshape(-1)[0])
        return np.zeros(2, dtype=np.float32), 0.0, True, False, {"score": -((a - 0.5) ** 2)}


def target_task() -> Task:
    return Task(
        name="target",
        make_env=Target,
        terms={"score": "score"},
        success=lambda ep: abs(float(ep.actions[-1][0]) - 0.5) < 0.2,
        defaults={"algo": "ppo", "n_envs": 8, "n_steps": 32, "episode_steps": 1},
    )


def test_ppo_learns_continuous_target():
    res = train(
        target_task(),
        method="constant",
        algo="ppo",
        total_steps=20_000,
        seed=0,
        init_weights={"task": 0.0, "score": 1.0},
        learner={"lr": 3e-3, "batch_size": 64, "n_epochs": 4},
    )
    assert res.success_rate > 0.8


def test_ppo_learns_bandit_with_oracle_weights():
    res = train(
        bandit_task(),
        method="oracle",
        algo="ppo",
        total_steps=6_000,
        seed=0,
        learner={"lr": 3e-3, "batch_size": 64, "n_epochs": 4},
    )
    assert res.success_rate > 0.9


def test_ppo_morse_resume_is_bit_for_bit(tmp_path):
    task = target_task()
    cfg = TrainConfig(
        task="target",
        method="morse",
        algo="ppo",
        total_steps=256 * 24,
        seed=2,
        n_envs=8,
        n_steps=32,
        grad_every=2,
        explore_every=4,
        checkpoint_every=5,
        learner={"batch_size": 64, "n_epochs": 2},
    )
    full = run_training(cfg, tmp_path / "a", task=task, progress=False)
    run_training(cfg, tmp_path / "b", task=task, progress=False, stop_after_epochs=11)
    resumed = run_training(cfg, tmp_path / "b", task=task, resume=True, progress=False)
    assert resumed.weights == full.weights and resumed.success_rate == full.success_rate


def test_adaptive_lr_follows_the_desired_kl_and_is_checkpointed():
    """With desired_kl the learning rate moves (down when updates overshoot the KL, up when they are timid),
    stays in rsl-rl's [1e-5, 1e-2], is logged, and a fresh learner loaded from the state has the same lr."""
    from morse.inner.ppo import PPO, PPOConfig

    def run(desired_kl: float) -> tuple[list[float], PPO]:
        res = train(
            target_task(), method="constant", algo="ppo", total_steps=8 * 32 * 6, seed=0,
            init_weights={"task": 0.0, "score": 1.0},
            learner={"lr": 3e-3, "batch_size": 64, "n_epochs": 4, "desired_kl": desired_kl},
        )  # fmt: skip
        return [row["train/lr"] for row in res.history], res

    timid, _ = run(1.0)  # KL far below half of 1.0: the lr grows to the cap
    assert timid[-1] == 1e-2 and timid == sorted(timid)
    eager, _ = run(1e-7)  # every update overshoots: the lr shrinks to the floor
    assert eager[-1] == 1e-5 and eager == sorted(eager, reverse=True)
    space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    a = PPO(2, space, 2, PPOConfig(desired_kl=0.01))
    a.opt.param_groups[0]["lr"] = 1.234e-4
    b = PPO(2, space, 2, PPOConfig(desired_kl=0.01))
    b.load_state_dict(a.state_dict())
    assert b.lr == 1.234e-4
    assert (
        "train/lr"
        not in train(target_task(), method="constant", algo="ppo", total_steps=8 * 32, seed=0).history[0]
    )
