"""``morse bench vec-throughput``: rollout speed of a vectorised task (physics and terms, no learner).

Steps ``N`` envs of a task's :class:`~morse.tasks.vec_env.VecEnv` with uniformly random actions on one
thread and reports env steps per second (``N`` x steps / wall time), the best of ``--repeats`` timed blocks
after a warm-up, for each ``N`` of ``--num-envs``. The results file records the machine, the device, the
load average at the end, the command, the commit and the code hash.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import time
from pathlib import Path
from typing import Any

from morse.utils import provenance
from morse.utils.io import atomic_write_json, command_line


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="quadcopter", help="a registered task with make_vec_env")
    p.add_argument("--num-envs", type=int, nargs="+", default=[64, 512, 4096])
    p.add_argument("--steps", type=int, default=200, help="timed steps per block")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default="results/throughput_quadcopter.json")


def measure(task_spec: str, num_envs: int, steps: int, repeats: int, device: str) -> dict[str, Any]:
    """``{"num_envs", "steps_per_s", "blocks_s"}`` of one env count (best of ``repeats`` blocks)."""
    import torch

    from morse.tasks.registry import make_task
    from morse.tasks.task import TaskError

    task = make_task(task_spec)
    if task.make_vec_env is None:
        raise TaskError(f"task {task.name!r} has no make_vec_env: vec-throughput times vectorised tasks")
    env = task.make_vec_env(num_envs, 0, device)
    gen = torch.Generator(device=env.device).manual_seed(0)
    low = torch.as_tensor(env.action_space.low, device=env.device)
    high = torch.as_tensor(env.action_space.high, device=env.device)

    def actions() -> torch.Tensor:
        u = torch.rand(num_envs, low.numel(), generator=gen, device=env.device)
        return low + u * (high - low)

    env.reset(list(range(num_envs)))
    for _ in range(min(steps, 20)):  # warm-up
        env.step(actions())
    blocks = []
    for _ in range(repeats):
        acts = [actions() for _ in range(steps)]  # drawn before the clock starts
        if env.device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        for a in acts:
            env.step(a)
        if env.device.type == "cuda":
            torch.cuda.synchronize()
        blocks.append(time.perf_counter() - t0)
    env.close()
    return {"num_envs": num_envs, "steps_per_s": num_envs * steps / min(blocks), "blocks_s": blocks}


def run(args: argparse.Namespace) -> int:
    import torch

    from morse.inner.env_factory import resolve_device

    torch.set_num_threads(1)
    if min(args.num_envs) < 1 or args.steps < 1 or args.repeats < 1:
        raise ValueError("--num-envs, --steps and --repeats must be >= 1")
    resolve_device(args.device)  # a missing CUDA device is named before any env is built
    rows = [measure(args.task, n, args.steps, args.repeats, args.device) for n in args.num_envs]
    out = Path(args.out)
    atomic_write_json(
        out,
        {
            "command": command_line(args),
            **provenance.current(),
            "versions": provenance.package_versions(),
            "task": args.task,
            "device": args.device,
            "torch_threads": 1,
            "machine": f"{platform.machine()}, {mp.cpu_count()} cores",
            "load_average_1min_at_end": os.getloadavg()[0],
            "what": "env steps/s of the VecEnv alone (physics + terms + automatic resets), random actions",
            "rows": rows,
        },
    )
    for r in rows:
        print(f"{args.task} N={r['num_envs']}: {r['steps_per_s']:,.0f} env steps/s")
    return 0
