"""Builds the inner learner named by ``algo`` with the task's defaults and the user's overrides."""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym

from morse.inner.reinforce import Reinforce, ReinforceConfig
from morse.tasks.task import Task


def _config(cls: type, task_defaults: dict[str, Any], overrides: dict[str, Any], algo: str) -> Any:
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"unknown {algo} settings {unknown}; valid: {sorted(known)}")
    kw = {k: v for k, v in task_defaults.items() if k in known}
    kw.update(overrides)
    if "hidden" in kw:
        kw["hidden"] = tuple(kw["hidden"])
    return cls(**kw)


def make_learner(
    algo: str,
    obs_dim: int,
    action_space: gym.Space,
    k: int,
    task: Task,
    overrides: dict[str, Any],
    seed: int = 0,
    device: str = "cpu",
) -> Any:
    """A learner implementing :class:`morse.inner.base.Learner`, its networks on ``device``."""
    defaults = dict(task.defaults.get(f"{algo}_config", {}))
    if algo == "reinforce":
        cfg = _config(ReinforceConfig, defaults, overrides, algo)
        return Reinforce(obs_dim, action_space, k, cfg, device=device)
    if algo == "ppo":
        from morse.inner.ppo import PPO, PPOConfig

        cfg = _config(PPOConfig, defaults, overrides, algo)
        return PPO(obs_dim, action_space, k, cfg, seed=seed, device=device)
    raise ValueError(f"unknown algo {algo!r}; valid choices: reinforce, ppo")
