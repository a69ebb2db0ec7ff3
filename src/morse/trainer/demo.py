"""``morse demo``: MORSE on ``cartpole-mo`` for a couple of minutes, then the weights found and a plot."""

from __future__ import annotations

import argparse

from morse.plotting.training import plot_run
from morse.trainer.api import train


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="cartpole-mo")
    p.add_argument("--method", default="morse")
    p.add_argument("--steps", type=int, default=150_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/demo")


def run(args: argparse.Namespace) -> int:
    print(f"MORSE demo: task={args.task} method={args.method} steps={args.steps} seed={args.seed}")
    res = train(
        args.task, method=args.method, total_steps=args.steps, seed=args.seed, out=args.out, progress=True
    )
    png = plot_run(
        res.history,
        res.run_dir / "success_weights.png",
        title=f"{args.task} / {args.method} / seed {args.seed}",
    )
    print("initial weights: " + ", ".join(f"{k}={v:+.3f}" for k, v in res.initial_weights.items()))
    print("final weights:   " + ", ".join(f"{k}={v:+.3f}" for k, v in res.weights.items()))
    jumps = sum(r["event"] == "jump" for r in res.history)
    print(f"exploration jumps: {jumps}; training env steps: {res.env_steps}; wall time {res.wall_s:.0f} s")
    print(f"success rate of the final policy (100 fresh episodes): {res.success_rate:.2f}")
    print(f"run directory: {res.run_dir} (metrics.jsonl, summary.json, {png.name})")
    return 0
