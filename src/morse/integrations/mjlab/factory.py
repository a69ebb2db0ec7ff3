"""An mjlab task as a morse Task: :func:`task` (``morse train mjlab:<task id>``)."""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from typing import Any

from mjlab.tasks.registry import list_tasks, load_env_cfg, load_rl_cfg

from morse.integrations.mjlab.env import MjlabVecEnv
from morse.integrations.mjlab.terms import RewardTerms, SuccessFn, VelocityCriteria, oracle_weights
from morse.tasks.task import Task, TaskError

#: Weight boxes of the two levels: the paper's Easy (its Isaac tasks' box) and Hard.
LEVELS = {"easy": (0.0, 1.0), "hard": (-1.0, 1.0)}


def task(
    task_id: str,
    success: SuccessFn | None = None,
    num_envs: int = 50,
    device: str = "cpu",
    level: str = "easy",
    zero_weight_signs: Mapping[str, float] | None = None,
    env_cfg: Any = None,
    verbose: bool = False,
) -> Task:
    """An mjlab task as a morse Task (see the module docstring for its terms, Oracle and success).

    Training defaults: PPO with the task's rsl-rl runner settings (rollout length, epochs, minibatches,
    learning rate adapted to its KL, value and entropy coefficients, network widths) and the outer-loop
    cadence of the paper's Unitree-A1 (``tab:hyperparameter``: a weight step every 20 epochs, an
    exploration check every 250).

    Args:
        task_id: An mjlab task id, e.g. ``"Mjlab-Velocity-Flat-Unitree-Go1"``.
        success: ``success(EpisodeStats) -> [N] bool``; default for ``*-Velocity-*`` tasks:
            :class:`VelocityCriteria` (the paper's A1 criteria), required for the others.
        num_envs: The default ``n_envs`` of a run (the paper's Isaac runs: 50).
        device: The default ``device`` of a run (the env's and the learner's).
        level: ``"easy"`` (weights in ``[0, 1]``, the paper's Isaac setting) or ``"hard"`` (``[-1, 1]``).
        zero_weight_signs: Signs of weight-0 terms (default: from their function's name).
        env_cfg: The env config to use instead of the registered one (e.g. a shorter episode).
        verbose: Let mjlab print its managers' tables when it builds an env.

    Raises:
        TaskError: Unknown task id or level, no success criterion for a non-velocity task.
    """
    if task_id not in list_tasks():
        raise TaskError(f"unknown mjlab task {task_id!r}; mjlab has: {', '.join(list_tasks())}")
    if level not in LEVELS:
        raise TaskError(f"mjlab: unknown level {level!r}; valid levels: {', '.join(LEVELS)}")
    cfg = copy.deepcopy(env_cfg) if env_cfg is not None else load_env_cfg(task_id)
    rl = load_rl_cfg(task_id)
    terms = RewardTerms.from_cfg(cfg, zero_weight_signs)
    bounds = LEVELS[level]
    oracle, _ = oracle_weights(terms, bounds)
    if success is None:
        if "-Velocity-" not in task_id:
            raise TaskError(f"mjlab task {task_id!r}: give success=fn(EpisodeStats) -> [N] bool")
        success = VelocityCriteria().success_fn(terms)
        judged = "the paper's A1 criteria (tracking error < 0.22, action rate < 40)"
    else:
        judged = "the user's criterion"
    groups = tuple(rl.obs_groups.get("actor") or rl.obs_groups.get("policy") or ("actor",))
    clip = rl.clip_actions

    def make_vec_env(n: int, seed: int, dev: str) -> MjlabVecEnv:
        return MjlabVecEnv(cfg, groups, clip, n, seed, dev, success, zero_weight_signs, verbose)

    alg = rl.algorithm
    steps = int(rl.num_steps_per_env)
    episode_steps = math.ceil(cfg.episode_length_s / (cfg.sim.mujoco.timestep * cfg.decimation))
    return Task(
        name=task_id,
        make_vec_env=make_vec_env,
        terms=terms.names,
        bounds=bounds,
        oracle=oracle,
        description=f"mjlab {task_id}: its {len(terms.names)} RewardManager terms; success: {judged}",
        defaults={
            "algo": "ppo",
            "n_envs": num_envs,
            "n_steps": steps,
            "device": device,
            "grad_every": 20,
            "explore_every": 250,
            "episode_steps": episode_steps,
            "ppo_config": {
                "n_epochs": int(alg.num_learning_epochs),
                "lr": float(alg.learning_rate),
                "batch_size": max(1, num_envs * steps // int(alg.num_mini_batches)),
                "desired_kl": float(alg.desired_kl) if alg.schedule == "adaptive" else None,
                "vf_coef": float(alg.value_loss_coef),
                "ent_coef": float(alg.entropy_coef),
                "gamma": float(alg.gamma),
                "gae_lambda": float(alg.lam),
                "clip_range": float(alg.clip_param),
                "max_grad_norm": float(alg.max_grad_norm),
                "hidden": tuple(rl.actor.hidden_dims),
            },
        },
    )
