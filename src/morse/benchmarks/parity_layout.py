"""The task side of ``morse bench ppo-vs-sb3 --task``: task specs, oracle weights and the PPO layout both
implementations share."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import fields
from typing import Any

from morse.tasks.task import Task, TaskError

#: PPO settings both implementations share (``PPOConfig`` names); with ``n_envs`` and ``n_steps`` the layout.
SHARED_PPO = (
    "batch_size",
    "n_epochs",
    "lr",
    "gamma",
    "gae_lambda",
    "clip_range",
    "clip_range_vf",
    "ent_coef",
    "vf_coef",
    "max_grad_norm",
    "normalize_advantage",
    "normalize_obs",
    "hidden",
    "log_std_init",
)
#: Layout keys present only where the task sets them (so the layouts of tasks without them stay as they were).
OPTIONAL_PPO = ("desired_kl",)


# ------------------------------------------------------------------------------------------- task specs
def parse_task_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """``"NAME[:key=value,...]"`` -> ``(NAME, kwargs)``; values (without commas): JSON, else strings.

    ``"hopper:level=hard"`` -> ``("hopper", {"level": "hard"})``; ``"my.py:fn"`` (a task file) has no ``=``
    after its last ``:`` and is kept whole (``"my.py:fn:level=hard"`` gives it kwargs).

    Raises:
        ValueError: A ``key=value`` part without a key.
    """
    head, sep, tail = spec.rpartition(":")
    if not sep or "=" not in tail:
        return spec, {}
    kwargs: dict[str, Any] = {}
    for part in tail.split(","):
        key, eq, value = part.partition("=")
        if not eq or not key.strip():
            raise ValueError(f"task spec {spec!r}: {part!r} is not key=value")
        try:
            kwargs[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            kwargs[key.strip()] = value
    return head, kwargs


def resolve_task(spec: str) -> tuple[Task, str, dict[str, Any]]:
    """The task of a ``--task`` spec, with its registry name and kwargs."""
    from morse.tasks.registry import make_task

    name, kwargs = parse_task_spec(spec)
    return make_task(name, **kwargs), name, kwargs


def task_weights(task: Task) -> dict[str, float]:
    """The task's oracle weights, every component named (missing -> 0).

    Raises:
        TaskError: The task has no oracle weights.
    """
    if task.oracle is None:
        raise TaskError(
            f"task {task.name!r} has no oracle weights: the parity benchmark trains both PPOs on them"
        )
    return {n: float(v) for n, v in zip(task.weight_names, task.weight_vector(task.oracle), strict=True)}


def task_layout(task: Task, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The shared layout: ``n_envs``, ``n_steps`` and :data:`SHARED_PPO` from the task's defaults (its
    ``ppo_config`` over :class:`~morse.inner.ppo.PPOConfig`'s), then ``overrides``.

    Raises:
        ValueError: An override names no layout key (the message lists them).
    """
    from morse.inner.ppo import PPOConfig
    from morse.trainer.config import TrainConfig

    ppo = {f.name: getattr(PPOConfig(), f.name) for f in fields(PPOConfig)}
    ppo.update(task.defaults.get("ppo_config", {}))
    base = TrainConfig()
    layout: dict[str, Any] = {
        "n_envs": int(task.defaults.get("n_envs", base.n_envs)),
        "n_steps": int(task.defaults.get("n_steps", base.n_steps)),
        **{k: ppo[k] for k in SHARED_PPO},
        **{k: ppo[k] for k in OPTIONAL_PPO if ppo[k] is not None},
    }
    for key, value in (overrides or {}).items():
        if key not in layout and key not in OPTIONAL_PPO:
            raise ValueError(f"--set {key}: not a layout key; valid: {', '.join(layout)}")
        layout[key] = value
    layout["hidden"] = [int(h) for h in layout["hidden"]]
    return layout


def learner_settings(layout: Mapping[str, Any]) -> dict[str, Any]:
    """The layout's :class:`~morse.inner.ppo.PPOConfig` fields (``TrainConfig.learner`` of our PPO's and
    rsl-rl's runs)."""
    return {k: layout[k] for k in (*SHARED_PPO, *OPTIONAL_PPO) if k in layout}


def sb3_settings(layout: Mapping[str, Any]) -> dict[str, Any]:
    """The layout as :func:`morse.benchmarks.ppo_reference.sb3_ppo`'s keyword arguments.

    Raises:
        ValueError: The layout has an adaptive learning rate (``desired_kl``), which SB3's PPO lacks.
    """
    if layout.get("desired_kl") is not None:
        raise ValueError(
            f"the layout sets desired_kl={layout['desired_kl']} (rsl-rl's adaptive learning rate), which "
            f"SB3's PPO does not have: leave sb3_ppo out (--impls) or --set desired_kl=null"
        )
    kw = {k: layout[k] for k in SHARED_PPO if k != "normalize_obs"}
    kw["hidden"] = tuple(kw["hidden"])
    return kw


def parse_sets(items: Sequence[str]) -> dict[str, Any]:
    """``["lr=1e-3", "hidden=[32,32]"]`` -> ``{"lr": 0.001, "hidden": [32, 32]}`` (JSON, else strings)."""
    out: dict[str, Any] = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out
