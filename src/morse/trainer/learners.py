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


def learner_config(algo: str, task: Task, overrides: dict[str, Any]) -> Any:
    """The ``algo`` learner's config: the task's ``<algo>_config`` defaults, then ``overrides``.

    Raises:
        ValueError: An unknown algo or setting (the message lists the valid ones).
    """
    defaults = dict(task.defaults.get(f"{algo}_config", {}))
    if algo == "reinforce":
        return _config(ReinforceConfig, defaults, overrides, algo)
    if algo == "ppo":
        from morse.inner.ppo import PPOConfig

        return _config(PPOConfig, defaults, overrides, algo)
    raise ValueError(f"unknown algo {algo!r}; valid choices: reinforce, ppo")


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
    cfg = learner_config(algo, task, overrides)
    if algo == "reinforce":
        return Reinforce(obs_dim, action_space, k, cfg, device=device)
    from morse.inner.ppo import PPO

    return PPO(obs_dim, action_space, k, cfg, seed=seed, device=device)
