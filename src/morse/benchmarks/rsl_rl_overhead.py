"""``morse bench rsl-rl-overhead``: what ``MorsePPO`` costs over rsl-rl's own PPO in the same runner.

Two rsl-rl ``OnPolicyRunner`` s train on one task, each on its own copy of the task's VecEnv
(:class:`~morse.integrations.rsl_rl.task_env.TaskVecEnv`), with the same runner config
(:func:`morse.integrations.rsl_rl.train.runner_config`): one with ``algorithm.class_name = "PPO"`` (rsl-rl's
PPO on the env's reward, the terms summed with the Oracle's weights), one with ``MorsePPO`` (the K-head
critic, the shaped reward of the components) at the same constant weights; optionally a third, ``MorsePPO``
with MORSE's outer loop. They run in interleaved rounds of ``--iterations`` iterations each (the order
rotating every round), so that the load of other processes, which drifts over minutes on a shared machine,
falls on every runner alike; the overhead of a round is its ``MorsePPO`` wall time over its ``PPO`` wall time
minus 1, reported with a bootstrap 95 % CI over rounds. The first round is a warm-up and is not counted.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from morse.utils.io import atomic_write_json, command_line
from morse.utils.optional import require
from morse.utils.provenance import current, package_versions
from morse.utils.stats import summarize

#: The runners compared, in their first round's order.
VARIANTS = ("rsl_rl_ppo", "morse_ppo_constant", "morse_ppo_morse")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="quadcopter", help="a registered task with Box actions")
    p.add_argument("--level", default="easy")
    p.add_argument("--n-envs", type=int, default=None, help="default: the task's n_envs")
    p.add_argument("--iterations", type=int, default=20, help="rsl-rl iterations per runner per round")
    p.add_argument("--rounds", type=int, default=6, help="timed rounds (after one warm-up round)")
    p.add_argument("--with-outer", action="store_true", help="also time MorsePPO with MORSE's outer loop")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", help="torch device of the envs and learners (cpu, cuda)")
    p.add_argument("--out", default="results/rsl_rl_overhead.json")


def _config(
    task: Any, spec: str, level: str, method: str, n_envs: int | None, seed: int, device: str = "cpu"
) -> Any:
    from morse.trainer.config import TrainConfig

    kw = TrainConfig.task_defaults(task.defaults)
    if n_envs is not None:
        kw["n_envs"] = n_envs
    kw["device"] = device
    return TrainConfig(task=spec, task_kwargs={"level": level}, method=method, seed=seed, **kw)


def build_runner(
    task: Any, spec: str, level: str, variant: str, n_envs: int | None, seed: int, device: str = "cpu"
) -> Any:
    """An ``OnPolicyRunner`` of one :data:`VARIANTS` entry on a fresh copy of ``task``'s VecEnv, on
    ``device``.

    Raises:
        ValueError: Unknown variant (names the valid ones).
    """
    import torch
    from rsl_rl.runners import OnPolicyRunner

    from morse.integrations.rsl_rl.task_env import TaskVecEnv
    from morse.integrations.rsl_rl.train import runner_config

    if variant not in VARIANTS:
        raise ValueError(f"rsl-rl-overhead: unknown variant {variant!r}; valid: {', '.join(VARIANTS)}")
    method = "morse" if variant == "morse_ppo_morse" else "constant"
    cfg = _config(task, spec, level, method, n_envs, seed, device)
    train_cfg = runner_config(cfg, task)
    if variant == "rsl_rl_ppo":
        train_cfg = copy.deepcopy(train_cfg)
        train_cfg["algorithm"]["class_name"] = "PPO"
        del train_cfg["algorithm"]["morse"]
    elif variant == "morse_ppo_constant" and task.oracle is not None:
        # MorsePPO at the weights that TaskVecEnv's summed reward uses (the Oracle's): the same objective.
        train_cfg["algorithm"]["morse"]["init_weights"] = dict(task.oracle)
    torch.manual_seed(seed)
    env = TaskVecEnv(task, cfg.n_envs, seed, cfg.device)
    with contextlib.redirect_stdout(io.StringIO()):
        return OnPolicyRunner(env, train_cfg, None, device=cfg.device)


def _device_name(device: str) -> str:
    """``device`` and, for a CUDA device, the GPU's name (what the timings were measured on)."""
    import torch

    if device.startswith("cuda") and torch.cuda.is_available():
        return f"{device} ({torch.cuda.get_device_name(torch.device(device))})"
    return device


def timed_rounds(runners: dict[str, Any], iterations: int, rounds: int) -> dict[str, list[float]]:
    """Wall seconds of ``iterations`` rsl-rl iterations per runner per round, ``{variant: [rounds]}``; the
    order of the runners rotates every round; one untimed warm-up round comes first."""
    names = list(runners)
    walls: dict[str, list[float]] = {n: [] for n in names}
    for r in range(rounds + 1):
        k = r % len(names)
        for name in names[k:] + names[:k]:
            t0 = time.perf_counter()
            with contextlib.redirect_stdout(io.StringIO()):
                runners[name].learn(iterations)
            if r > 0:
                walls[name].append(time.perf_counter() - t0)
    return walls


def run(args: argparse.Namespace) -> int:
    """Time the runners, write ``--out`` (command, commit, versions, per-round walls and overheads)."""
    require("rsl_rl", "rsl-rl", "morse bench rsl-rl-overhead")
    import torch

    from morse.inner.env_factory import resolve_device
    from morse.tasks.registry import make_task

    resolve_device(args.device)  # a missing CUDA device is named before any runner is built
    torch.set_num_threads(1)
    task = make_task(args.task, level=args.level)
    variants = VARIANTS if args.with_outer else VARIANTS[:2]
    runners = {
        v: build_runner(task, args.task, args.level, v, args.n_envs, args.seed, args.device) for v in variants
    }
    env = runners["rsl_rl_ppo"].env
    walls = timed_rounds(runners, args.iterations, args.rounds)
    base = np.asarray(walls["rsl_rl_ppo"])
    overheads = {v: (np.asarray(walls[v]) / base - 1.0).tolist() for v in variants[1:]}
    steps = args.iterations * env.num_envs * runners["rsl_rl_ppo"].cfg["num_steps_per_env"]
    body = {
        "command": command_line(args),
        **current(),
        "versions": package_versions(),
        "task": f"{args.task}-{args.level}",
        "n_envs": env.num_envs,
        "iterations_per_round": args.iterations,
        "env_steps_per_round": steps,
        "rounds": args.rounds,
        "torch_threads": 1,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "device": _device_name(args.device),
        "load_average_1min_at_end": os.getloadavg()[0],
        "wall_s": {v: {**summarize(w), "rounds": w} for v, w in walls.items()},
        "overhead_vs_rsl_rl_ppo": {v: {**summarize(o), "rounds": o} for v, o in overheads.items()},
    }
    atomic_write_json(args.out, body)
    for v, o in body["overhead_vs_rsl_rl_ppo"].items():
        lo, hi = o["ci95"]
        print(f"{v}: {o['mean']:+.1%} [{lo:+.1%}, {hi:+.1%}] over rsl-rl's PPO (n = {o['n']} rounds)")
    print(f"-> {Path(args.out)}")
    return 0
