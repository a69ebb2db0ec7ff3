"""``morse train SPEC --method M --algo A --steps N --seed S --out DIR`` and ``morse train --resume DIR``.

``--algo rsl-rl`` (and ``--resume`` of such a run) is carried out by
``morse.integrations.rsl_rl.train.run``: the command line routes it there (``morse.cli``).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from morse.trainer.config import ALGOS, METHODS, TrainConfig
from morse.trainer.run_dir import RunDir


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", nargs="?", help="registered task name (e.g. cartpole-mo) or file.py:function")
    p.add_argument("--method", default="morse", choices=METHODS)
    p.add_argument(
        "--algo",
        default=None,
        choices=[*ALGOS, "rsl-rl"],
        help="inner learner (default: the task's); rsl-rl: rsl-rl's OnPolicyRunner with MorsePPO and the "
        "task's PPO settings (extra rsl-rl)",
    )
    p.add_argument("--steps", type=int, default=None, help="training env steps (default: the task's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--level", default=None, help="difficulty level for tasks that have them (easy, hard)")
    p.add_argument("--out", default=None, help="run directory (default: runs/<task>-<method>-s<seed>)")
    p.add_argument(
        "--resume", default=None, metavar="DIR", help="continue the run in DIR from its checkpoint"
    )
    p.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="any TrainConfig field, JSON values, e.g. explore_every=50 learner='{\"lr\":3e-4}'",
    )
    p.add_argument("--no-progress", action="store_true")


def config_from_args(args: argparse.Namespace) -> tuple[TrainConfig, Any, str, bool]:
    """The run's config, its task (None: rebuilt from the config), its directory and whether it resumes.

    ``--algo rsl-rl`` reads the task's PPO settings: its config has ``algo="ppo"``.

    Raises:
        ValueError: Neither a SPEC nor ``--resume``; invalid settings (named by :class:`TrainConfig`).
    """
    from morse.tasks.registry import make_task, portable_spec

    if args.resume:
        cfg_dict = RunDir(args.resume).read_config()
        return TrainConfig.from_dict(cfg_dict), None, args.resume, True
    if not args.spec:
        raise ValueError("give a task SPEC (e.g. cartpole-mo) or --resume DIR")
    task_kwargs = {"level": args.level} if args.level else {}
    task = make_task(args.spec, **task_kwargs)
    kw: dict[str, Any] = TrainConfig.task_defaults(task.defaults)
    kw.update(TrainConfig.parse_overrides(args.set))
    if args.algo:
        kw["algo"] = "ppo" if args.algo == "rsl-rl" else args.algo
    if args.steps:
        kw["total_steps"] = args.steps
    spec = portable_spec(args.spec)
    cfg = TrainConfig(task=spec, task_kwargs=task_kwargs, method=args.method, seed=args.seed, **kw)
    tag = "-rsl-rl" if args.algo == "rsl-rl" else ""
    out = args.out or str(Path("runs") / f"{task.name}-{args.method}{tag}-s{args.seed}")
    return cfg, task, out, False


def print_result(run_dir: Any, weights: dict[str, float], success: float, episodes: int) -> None:
    print(f"run directory: {run_dir}")
    print("final weights: " + ", ".join(f"{k}={v:+.3f}" for k, v in weights.items()))
    print(f"success rate ({episodes} fresh episodes): {success:.3f}")


def run(args: argparse.Namespace) -> int:
    from morse.trainer.api import run_training

    cfg, task, out, resume = config_from_args(args)
    res = run_training(cfg, out, task=task, resume=resume, progress=not args.no_progress)
    print_result(res.run_dir, res.weights, res.success_rate, cfg.eval_episodes)
    return 0
