"""MuJoCo tasks: ``halfcheetah``, ``hopper``, ``walker2d`` (paper Sec. 5.2, tables ``tab:definition`` and
``tab:hyperparameter``, App. A.2), each at level ``easy`` (weights in [0, 1]) or ``hard`` ([-1, 1]).

Gymnasium v5 environments with 100-step episodes. Terms: ``forward`` (dx/dt, the env's ``x_velocity``),
``ctrl`` (``-||a||^2`` of the action as applied, i.e. clipped to [-1, 1]) and, for Hopper and Walker2d,
``survival`` (+1 per step; the env terminates when unhealthy). Success: the episode survives all 100 steps,
its final ``x_position`` is beyond the task's threshold, and ``||a_t||^2`` stays within the control
threshold at every step (Hopper and Walker2d: also the episode's mean ``||a_t||^2``, see ``THRESHOLDS``).
Oracle weights are the table's.

Thresholds: ``TABLE_THRESHOLDS`` are the paper's; ``THRESHOLDS`` are the ones used, from the paper's
protocol (App. A.2) with deterministic evaluation (``results/calibration/calibration.json``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from morse.tasks.task import Episode, Task, TaskError

EPISODE_STEPS = 100
LEVELS = {"easy": (0.0, 1.0), "hard": (-1.0, 1.0)}


@dataclass(frozen=True)
class Thresholds:
    """Success thresholds: final x beyond ``x_final``; ``||a_t||^2 <= ctrl`` at every step; and, where set,
    the episode's mean ``||a_t||^2 <= ctrl_mean`` (for envs whose converged Oracle saturates the action box
    at some step of every episode, so that no per-step limit binds)."""

    x_final: float
    ctrl: float
    ctrl_mean: float | None = None


#: tab:definition, read as ``-||a||^2 >= -ctrl`` on the raw action.
TABLE_THRESHOLDS = {
    "halfcheetah": Thresholds(5.0, 0.6),
    "hopper": Thresholds(0.8, 0.004),
    "walker2d": Thresholds(0.8, 0.006),
}
#: Thresholds in use: ``morse experiment mujoco --calibrate`` (``results/calibration/calibration.json``,
#: rule in :mod:`morse.benchmarks.calibration`) from the Oracle's mean-action episodes on held-out seeds.
#: Hopper and Walker2d keep the paper's x > 0.8, HalfCheetah keeps the paper's x > 5 where the Oracle reaches
#: it; control is a per-step limit on ||a_t||^2, or (Hopper and Walker2d, where a calibration seed's Oracle
#: saturates the box at some step of its episodes, so that no per-step limit binds) a limit on the episode's
#: mean ||a_t||^2.
THRESHOLDS = {
    "halfcheetah": Thresholds(5.0, 1.583),
    "hopper": Thresholds(0.8, 3.0, ctrl_mean=1.97),
    "walker2d": Thresholds(0.8, 6.0, ctrl_mean=3.487),
}
#: Env steps per run (the task default and the headline's budget), by
#: :func:`morse.benchmarks.calibration.budget` from the same calibration.
BUDGETS = {"halfcheetah": 5_000_000, "hopper": 2_000_000, "walker2d": 3_500_000}
#: The explorer's minimum try (the task default ``min_try_epochs``): the calibrated Oracle's epochs to 80 %
#: success on its median seed, from the same calibration (``try_epochs``).
MIN_TRY_EPOCHS = {"halfcheetah": 60, "hopper": 15, "walker2d": 45}

_SPECS: dict[str, dict[str, Any]] = {
    "halfcheetah": {
        "env_id": "HalfCheetah-v5",
        "terms": ("forward", "ctrl"),
        "oracle": {"forward": 0.4, "ctrl": 1.0},
        "hp": {"n_epochs": 10, "grad_every": 5, "explore_every": 25},
    },
    "hopper": {
        "env_id": "Hopper-v5",
        "terms": ("survival", "forward", "ctrl"),
        "oracle": {"survival": 1.0, "forward": 1.0, "ctrl": 0.002},
        "hp": {"n_epochs": 10, "grad_every": 5, "explore_every": 25},
    },
    "walker2d": {
        "env_id": "Walker2d-v5",
        "terms": ("survival", "forward", "ctrl"),
        "oracle": {"survival": 1.0, "forward": 1.0, "ctrl": 0.002},
        "hp": {"n_epochs": 20, "grad_every": 15, "explore_every": 50},
    },
}


def _forward(obs: np.ndarray, action: Any, next_obs: np.ndarray, info: dict) -> float:
    return float(info["x_velocity"])


def _ctrl(obs: np.ndarray, action: Any, next_obs: np.ndarray, info: dict) -> float:
    a = np.asarray(action, dtype=np.float64)
    return -float(a @ a)


def _survival(obs: np.ndarray, action: Any, next_obs: np.ndarray, info: dict) -> float:
    return 1.0


_TERM_FNS: dict[str, Callable[..., float]] = {"forward": _forward, "ctrl": _ctrl, "survival": _survival}


def make_success(th: Thresholds) -> Callable[[Episode], bool]:
    def success(ep: Episode) -> bool:
        if ep.length < EPISODE_STEPS or ep.terminated:
            return False
        if float(ep.infos[-1]["x_position"]) <= th.x_final:
            return False
        if th.ctrl_mean is not None and float(-np.mean(ep.terms["ctrl"])) > th.ctrl_mean:
            return False
        return bool(np.all(ep.terms["ctrl"] >= -th.ctrl))

    return success


def mujoco_task(name: str, level: str = "easy", thresholds: Thresholds | None = None) -> Task:
    """One of the MuJoCo tasks at a level.

    Raises:
        TaskError: For an unknown task name or level.
    """
    if name not in _SPECS:
        raise TaskError(f"unknown MuJoCo task {name!r}; valid: {', '.join(_SPECS)}")
    if level not in LEVELS:
        raise TaskError(f"task {name!r}: unknown level {level!r}; valid levels: {', '.join(LEVELS)}")
    spec = _SPECS[name]
    th = thresholds or THRESHOLDS[name]
    env_id = spec["env_id"]

    def make_env() -> gym.Env:
        return gym.make(env_id, max_episode_steps=EPISODE_STEPS, disable_env_checker=True)

    hp = spec["hp"]
    return Task(
        name=f"{name}-{level}",
        make_env=make_env,
        terms={t: _TERM_FNS[t] for t in spec["terms"]},
        success=make_success(th),
        bounds=LEVELS[level],
        oracle=spec["oracle"],
        description=f"{env_id}, {EPISODE_STEPS} steps: final x > {th.x_final}, ||a||^2 <= {th.ctrl} per step"
        + ("" if th.ctrl_mean is None else f", mean ||a||^2 <= {th.ctrl_mean}"),
        defaults={
            "algo": "ppo",
            "n_envs": 32,
            "n_steps": 512,
            "grad_every": hp["grad_every"],
            "explore_every": hp["explore_every"],
            # The ``morse`` gate waits for weights with P > 0, and at P = 0 judges a try once it has lasted
            # as long as the Oracle's weights take to show success (see OuterLoop._inner_still_improving).
            "wait_needs_success": True,
            "min_try_epochs": MIN_TRY_EPOCHS[name],
            "episode_steps": EPISODE_STEPS,
            "total_steps": BUDGETS[name],
            "ppo_config": {"n_epochs": hp["n_epochs"]},
        },
    )
