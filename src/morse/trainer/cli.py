"""``morse train SPEC --method M --algo A --steps N --seed S --out DIR`` and ``morse train --resume DIR``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from morse.trainer.config import ALGOS, METHODS, TrainConfig
from morse.trainer.run_dir import RunDir


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", nargs="?", help="registered task name (e.g. cartpole-mo) or file.py:function")
    p.add_argument("--method", default="morse", choices=METHODS)
    p.add_argument("--algo", default=None, choices=ALGOS, help="inner learner (default: the task's)")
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


def run(args: argparse.Namespace) -> int:
    from morse.tasks.registry import make_task
    from morse.trainer.api import run_training

    if args.resume:
        run_dir = RunDir(args.resume)
        cfg_dict = run_dir.read_config()
        cfg_dict.pop("commit", None)
        cfg = TrainConfig.from_dict(cfg_dict)
        res = run_training(cfg, run_dir.path, resume=True, progress=not args.no_progress)
    else:
        if not args.spec:
            raise ValueError("give a task SPEC (e.g. cartpole-mo) or --resume DIR")
        task_kwargs = {"level": args.level} if args.level else {}
        task = make_task(args.spec, **task_kwargs)
        extra = TrainConfig.parse_overrides(args.set)
        kw: dict[str, Any] = TrainConfig.task_defaults(task.defaults)
        kw.update(extra)
        if args.algo:
            kw["algo"] = args.algo
        if args.steps:
            kw["total_steps"] = args.steps
        cfg = TrainConfig(task=args.spec, task_kwargs=task_kwargs, method=args.method, seed=args.seed, **kw)
        out = args.out or str(Path("runs") / f"{task.name}-{args.method}-s{args.seed}")
        res = run_training(cfg, out, task=task, progress=not args.no_progress)
    print(f"run directory: {res.run_dir}")
    print("final weights: " + ", ".join(f"{k}={v:+.3f}" for k, v in res.weights.items()))
    print(f"success rate ({cfg.eval_episodes} fresh episodes): {res.success_rate:.3f}")
    return 0
