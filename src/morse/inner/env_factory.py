"""Building the VecEnv a task trains on, and checking what it returns.

:func:`build_vec_env` returns the task's own VecEnv (``Task.make_vec_env``), checked against the task, or
:class:`~morse.inner.gym_vec_env.GymVecEnv` over its Gymnasium ``make_env``. :func:`check_step` checks the
shapes of every :class:`~morse.tasks.vec_env.VecStep` (no device synchronisation), so that a VecEnv that
gets them wrong is named at once rather than broadcast into the rollout.
"""

from __future__ import annotations

import torch

from morse.inner.gym_vec_env import GymVecEnv, check_spaces
from morse.tasks.task import Task, TaskError
from morse.tasks.vec_env import VecEnv, VecStep


def resolve_device(name: str | torch.device) -> torch.device:
    """``name`` as a torch device, refused with a clear message where it does not exist here.

    Raises:
        ValueError: A CUDA device on a machine (or torch build) without it.
    """
    device = torch.device(name)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(
                f"device={str(name)!r}: this torch build or machine has no CUDA device; use 'cpu'"
            )
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ValueError(f"device={str(name)!r}: only {torch.cuda.device_count()} CUDA device(s) here")
    return device


def _same_device(a: torch.device, b: torch.device) -> bool:
    """``cuda`` and ``cuda:0`` name the same device when the current device is 0."""
    if a.type != b.type:
        return False
    if a.type != "cuda":
        return True
    current = torch.cuda.current_device() if torch.cuda.is_available() else 0
    return (current if a.index is None else a.index) == (current if b.index is None else b.index)


def build_vec_env(
    task: Task,
    n: int,
    seed: int,
    device: torch.device,
    workers: int = 0,
    backend: str = "local",
    label: str = "",
) -> VecEnv:
    """The task's VecEnv of ``n`` envs on ``device``: its ``make_vec_env`` (checked against the task), or
    :class:`GymVecEnv` over its ``make_env``.

    Raises:
        TaskError: The VecEnv does not match the task (count, term names, device, spaces).
        ValueError: ``workers`` / ``backend`` set for a task that brings its own VecEnv.
    """
    if task.make_vec_env is None:
        return GymVecEnv(task, n, workers, backend, device, label)
    if workers or backend != "local":
        raise ValueError(
            f"task {task.name!r} brings its own VecEnv: env_workers / env_backend do not apply "
            f"(got {workers}, {backend!r})"
        )
    try:
        env = task.make_vec_env(n, seed, str(device))
    except Exception as exc:
        raise TaskError(f"task {task.name!r}: make_vec_env raised {type(exc).__name__}: {exc}") from exc
    problems = []
    if not isinstance(env, VecEnv):
        problems.append(f"it returned a {type(env).__name__}, not a morse VecEnv")
    else:
        if env.num_envs != n:
            problems.append(f"num_envs {env.num_envs} != {n}")
        if tuple(env.term_names) != tuple(task.term_names):
            problems.append(f"term_names {list(env.term_names)} != the task's terms {task.term_names}")
        if not _same_device(torch.device(env.device), device):
            problems.append(f"device {env.device} != {device}")
    if problems:
        raise TaskError(f"task {task.name!r}: make_vec_env: {'; '.join(problems)}")
    check_spaces(task, env)
    return env


def check_step(task: Task, step: VecStep, n: int, obs_dim: int, k1: int) -> None:
    """Shapes of a VecStep (no device sync); a mismatch names the task and the field."""
    want = {"obs": (n, obs_dim), "final_obs": (n, obs_dim), "terms": (n, k1), "terminated": (n,),
            "truncated": (n,), "success": (n,), "length": (n,), "term_sums": (n, k1)}  # fmt: skip
    bad = [f"{f} {tuple(getattr(step, f).shape)} (expected {s})" for f, s in want.items()
           if tuple(getattr(step, f).shape) != s]  # fmt: skip
    if bad:
        raise TaskError(f"task {task.name!r}: VecEnv.step returned {', '.join(bad)}")
