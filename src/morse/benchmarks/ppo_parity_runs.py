"""The runs of ``morse bench ppo-vs-sb3`` (:mod:`morse.benchmarks.ppo_parity`): one implementation trained
on a task's shaped reward, then scored by the trainer's own deterministic evaluation."""

from __future__ import annotations

import shutil
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from morse.benchmarks.parity_layout import learner_settings, resolve_task, sb3_settings
from morse.tasks.task import Task
from morse.utils import provenance


# ------------------------------------------------------------------------------------------- evaluation
def evaluate(
    task: Task,
    weights: Mapping[str, float],
    act: Any,
    n_episodes: int,
    seed: int,
    obs_transform: Any = None,
) -> dict[str, Any]:
    """Success rate and mean shaped return of ``act`` on exactly ``n_episodes`` fresh episodes.

    The trainer's own evaluation (:meth:`morse.inner.runner.TaskRunner.evaluation_episodes`: one episode
    per env slot per round, resets seeded from ``seed``, success judged by the task), so both
    implementations are scored by the same code on the same episodes.

    Args:
        task: The task.
        weights: The shaped reward's weights (for the return: ``sum_k w_k term_k + w_task 1[success]``).
        act: ``obs [m, obs_dim] (torch) -> actions``, deterministic for what this benchmark reports.
        n_episodes: Episodes.
        seed: Seeds the resets.
        obs_transform: Applied frozen to the raw observations before ``act`` (ours: the learner's).

    Returns:
        ``{"success", "return", "episodes", "mean_length"}``.
    """
    from morse.inner.runner import TaskRunner

    runner = TaskRunner(task, min(32, n_episodes), seed)
    try:
        eps = [r for _, _, r in runner.evaluation_episodes(act, n_episodes, seed, obs_transform)]
    finally:
        runner.close()
    w_task = float(weights.get("task", 0.0))
    returns = [
        sum(float(weights.get(n, 0.0)) * v for n, v in r.term_sums.items()) + w_task * r.success for r in eps
    ]
    return {
        "success": float(np.mean([r.success for r in eps])),
        "return": float(np.mean(returns)),
        "episodes": len(eps),
        "mean_length": float(np.mean([r.length for r in eps])),
    }


# ------------------------------------------------------------------------------------------- one run each
def _fresh_run_dir(cfg: dict, task: Task, impl: str, seed: int) -> Path:
    """The run's directory, emptied: an interrupted run restarts (results are those of uninterrupted runs)."""
    run_dir = Path(cfg["runs_dir"]) / f"{task.name}_{impl}_s{seed}"
    if run_dir.exists():
        shutil.rmtree(run_dir)
    return run_dir


def _oracle_config(name: str, kwargs: dict[str, Any], layout: dict[str, Any], steps: int, seed: int) -> Any:
    """The TrainConfig of our PPO's and rsl-rl's runs: the oracle weights held, the shared layout."""
    from morse.trainer.config import TrainConfig

    return TrainConfig(
        task=name,
        task_kwargs=kwargs,
        method="oracle",
        algo="ppo",
        total_steps=steps,
        seed=seed,
        n_envs=layout["n_envs"],
        n_steps=layout["n_steps"],
        persistent_episodes=True,
        eval_episodes=0,
        checkpoint_every=10**6,
        learner=learner_settings(layout),
    )


def _run_morse(
    task: Task, name: str, kwargs: dict[str, Any], layout: dict[str, Any], steps: int, seed: int, cfg: dict
) -> dict[str, Any]:
    from morse.trainer.api import run_training
    from morse.trainer.run_dir import RunDir
    from morse.trainer.trainer import Trainer

    run_dir = _fresh_run_dir(cfg, task, "morse_ppo", seed)
    config = _oracle_config(name, kwargs, layout, steps, seed)
    t0 = time.perf_counter()
    run_training(config, run_dir, task=task, progress=False)
    wall = time.perf_counter() - t0
    trainer = Trainer(config, task)  # the run's learner, from its final checkpoint
    try:
        state = RunDir(run_dir).load_checkpoint()
        if state is None:
            raise RuntimeError(f"{run_dir}: training finished without a checkpoint")
        trainer.load_state_dict(state)
        learner = trainer.learner
        ev = evaluate(
            task, cfg["weights"], learner.actor.mode, cfg["eval_episodes"], seed, learner.transform_obs
        )
    finally:
        trainer.runner.close()
    return {
        **ev,
        "env_steps": config.n_epochs * config.steps_per_epoch,
        "wall_s": wall,
        "run_dir": str(run_dir),
    }


def _run_sb3(task: Task, layout: dict[str, Any], steps: int, seed: int, cfg: dict) -> dict[str, Any]:
    import torch

    from morse.benchmarks.ppo_reference import sb3_ppo
    from morse.integrations.gymnasium import ShapedReward
    from morse.utils.optional import require

    require("stable_baselines3", "sb3", "The SB3 side of the parity benchmark")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    weights = cfg["weights"]
    venv = make_vec_env(
        lambda: ShapedReward(task.make_env(), task, weights), n_envs=layout["n_envs"], seed=seed
    )
    if layout["normalize_obs"]:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0, epsilon=1e-8)
    model = sb3_ppo(venv, seed, n_steps=layout["n_steps"], **sb3_settings(layout))
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - t0
    obs_shape = model.observation_space.shape

    def act(raw: torch.Tensor) -> torch.Tensor:
        o = raw.numpy().reshape(len(raw), *obs_shape)
        if layout["normalize_obs"]:
            o = venv.normalize_obs(o)  # frozen statistics (normalize_obs never updates them)
        return torch.as_tensor(model.predict(o, deterministic=True)[0])

    ev = evaluate(task, weights, act, cfg["eval_episodes"], seed)
    venv.close()
    return {**ev, "env_steps": int(model.num_timesteps), "wall_s": wall}


def _run_rsl_rl(
    task: Task, name: str, kwargs: dict[str, Any], layout: dict[str, Any], steps: int, seed: int, cfg: dict
) -> dict[str, Any]:
    from morse.utils.optional import require

    require("rsl_rl", "rsl-rl", "The rsl-rl side of the parity benchmark")
    from morse.integrations.rsl_rl.train import load_policy, train_rsl_rl

    run_dir = _fresh_run_dir(cfg, task, "rsl_rl_ppo", seed)
    config = _oracle_config(name, kwargs, layout, steps, seed)
    t0 = time.perf_counter()
    summary = train_rsl_rl(config, run_dir, task)
    wall = time.perf_counter() - t0
    ev = evaluate(task, cfg["weights"], load_policy(run_dir, task), cfg["eval_episodes"], seed)
    return {**ev, "env_steps": summary["env_steps"], "wall_s": wall, "run_dir": str(run_dir)}


def run_job(job: tuple[str, str, int, int, dict[str, Any], dict[str, Any]]) -> dict[str, Any]:
    """One ``(task spec, impl, seed)`` run, in its own process; returns its row."""
    import torch

    torch.set_num_threads(1)
    spec, impl, seed, steps, layout, cfg = job
    task, name, kwargs = resolve_task(spec)
    if impl == "morse_ppo":
        res = _run_morse(task, name, kwargs, layout, steps, seed, cfg)
    elif impl == "rsl_rl_ppo":
        res = _run_rsl_rl(task, name, kwargs, layout, steps, seed, cfg)
    else:
        res = _run_sb3(task, layout, steps, seed, cfg)
    return {"task": spec, "impl": impl, "seed": seed, **res, **provenance.current()}
