"""Our PPO against Stable-Baselines3's on standard Hopper-v5, and the throughput of the whole loop.

* ``morse bench ppo-vs-sb3``: default reward, 1000-step episodes, same hyperparameters on both sides
  (32 envs x 512 steps, minibatch 512, 10 epochs, lr 3e-4, clip 0.2, GAE 0.95, vf 0.5, max grad norm 1.0,
  entropy 0, observation normalisation, 64x64 tanh actor and critic, orthogonal init). Score: mean return of
  the training episodes that finished in the last 10 % of the steps. Resumable: finished (impl, seed) pairs
  in the results file are skipped.
* ``morse bench throughput``: end-to-end env steps/s of SB3 PPO, our PPO with constant weights (our env
  stepping, an env worker process, Gymnasium's Sync/AsyncVectorEnv), and full MORSE (hypergradient +
  exploration) on the same layout with 1 torch thread, measured one after another in one process.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from morse.tasks.task import Task
from morse.trainer.config import TrainConfig
from morse.utils.io import atomic_write_json, command_line, git_commit, read_json
from morse.utils.optional import require
from morse.utils.procs import imap_processes
from morse.utils.stats import summarize

ENV_ID = "Hopper-v5"
LAYOUT = {"n_envs": 32, "n_steps": 512, "batch_size": 512, "n_epochs": 10, "lr": 3e-4}


def hopper_default_task() -> Task:
    """Hopper-v5 with its own reward as three constant-weight terms (weights 1, task weight 0)."""
    import gymnasium as gym

    return Task(
        name="hopper-default-reward",
        make_env=lambda: gym.make(ENV_ID, disable_env_checker=True),
        terms={"forward": "reward_forward", "ctrl": "reward_ctrl", "survive": "reward_survive"},
        success=lambda ep: False,
        bounds=(0.0, 1.0),
        defaults={"episode_steps": 1000},
    )


def _morse_config(steps: int, seed: int, method: str = "constant") -> TrainConfig:
    return TrainConfig(
        task="hopper-default-reward",
        method=method,
        algo="ppo",
        total_steps=steps,
        seed=seed,
        n_envs=LAYOUT["n_envs"],
        n_steps=LAYOUT["n_steps"],
        persistent_episodes=True,
        eval_episodes=0,
        init_weights={"task": 0.0, "forward": 1.0, "ctrl": 1.0, "survive": 1.0},
        checkpoint_every=10**6,
        learner={"n_epochs": LAYOUT["n_epochs"], "batch_size": LAYOUT["batch_size"], "lr": LAYOUT["lr"]},
    )


def sb3_ppo(
    venv: Any,
    seed: int,
    n_steps: int,
    batch_size: int,
    n_epochs: int,
    lr: float,
    gamma: float = 0.99,
    gae_lambda: float = 0.95,
    clip_range: float = 0.2,
    clip_range_vf: float | None = None,
    ent_coef: float = 0.0,
    vf_coef: float = 0.5,
    max_grad_norm: float = 1.0,
    normalize_advantage: bool = True,
    hidden: tuple[int, ...] = (64, 64),
    log_std_init: float = 0.0,
) -> Any:
    """SB3 PPO on ``venv`` with our PPO's settings (``MlpPolicy``: separate ``hidden`` tanh actor and critic,
    orthogonal init, state-independent log-std); the one SB3 setup of every comparison with our PPO."""
    sb3 = require("stable_baselines3", "sb3", "The SB3 reference")
    return sb3.PPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=batch_size,
        n_epochs=n_epochs,
        learning_rate=lr,
        gamma=gamma,
        gae_lambda=gae_lambda,
        clip_range=clip_range,
        clip_range_vf=clip_range_vf,
        ent_coef=ent_coef,
        vf_coef=vf_coef,
        max_grad_norm=max_grad_norm,
        normalize_advantage=normalize_advantage,
        policy_kwargs={
            "net_arch": {"pi": list(hidden), "vf": list(hidden)},
            "log_std_init": log_std_init,
        },
        seed=seed,
        verbose=0,
        device="cpu",
    )


def _sb3_model(seed: int) -> Any:
    require("stable_baselines3", "sb3", "The SB3 reference")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(
        make_vec_env(ENV_ID, n_envs=LAYOUT["n_envs"], seed=seed), norm_obs=True, norm_reward=False
    )
    return sb3_ppo(
        venv,
        seed,
        n_steps=LAYOUT["n_steps"],
        batch_size=LAYOUT["batch_size"],
        n_epochs=LAYOUT["n_epochs"],
        lr=LAYOUT["lr"],
    )


def _final_return(episodes: list[tuple[int, float]], steps: int) -> float:
    tail = [r for t, r in episodes if t > 0.9 * steps]
    if not tail:
        raise ValueError("no training episode finished in the last 10 % of the steps")
    return float(np.mean(tail))


def _run_sb3(seed: int, steps: int) -> dict[str, Any]:
    from stable_baselines3.common.callbacks import BaseCallback

    class Episodes(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.episodes: list[tuple[int, float]] = []

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    self.episodes.append((self.num_timesteps, float(info["episode"]["r"])))
            return True

    model = _sb3_model(seed)
    cb = Episodes()
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, callback=cb)
    return {"return": _final_return(cb.episodes, steps), "wall_s": time.perf_counter() - t0}


def _run_morse(seed: int, steps: int) -> dict[str, Any]:
    from morse.trainer.api import run_training

    t0 = time.perf_counter()
    res = run_training(_morse_config(steps, seed), None, task=hopper_default_task(), progress=False)
    eps = []
    for row in res.history:  # episode-weighted mean return of each epoch's finished episodes
        if row["episodes"]:
            eps += [(row["env_steps"], sum(v for v in row["terms"].values()))] * row["episodes"]
    return {"return": _final_return(eps, steps), "wall_s": time.perf_counter() - t0}


def _job(args: tuple[str, int, int]) -> tuple[str, int, dict[str, Any]]:
    import torch

    torch.set_num_threads(1)
    impl, seed, steps = args
    return impl, seed, (_run_sb3 if impl == "sb3_ppo" else _run_morse)(seed, steps)


def add_vs_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=1_000_000)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--out", default="results/ppo_vs_sb3.json")
    p.add_argument("--workers", type=int, default=2)


def run_vs(args: argparse.Namespace) -> int:
    out = Path(args.out)
    data = read_json(out) if out.is_file() else {}
    done = {
        (impl, r["seed"]): r
        for impl in ("morse_ppo", "sb3_ppo")
        for r in data.get(impl, {}).get("runs", [])
        if data.get("steps") == args.steps
    }
    jobs = [
        (impl, s, args.steps)
        for s in range(args.seeds)
        for impl in ("morse_ppo", "sb3_ppo")
        if (impl, s) not in done
    ]
    command = command_line(args)

    def write() -> None:
        body: dict[str, Any] = {
            "command": command,
            "commit": git_commit(),
            "env": ENV_ID,
            "steps": args.steps,
            "layout": LAYOUT,
            "machine": f"{platform.machine()}, {mp.cpu_count()} cores",
        }
        for impl in ("morse_ppo", "sb3_ppo"):
            runs = sorted((r for (i, _), r in done.items() if i == impl), key=lambda r: r["seed"])
            if runs:
                s = summarize([r["return"] for r in runs])
                body[impl] = {
                    "mean": s["mean"],
                    "std": s["std"],
                    "ci95": s["ci95"],
                    "n": s["n"],
                    "seeds": [r["seed"] for r in runs],
                    "runs": runs,
                }
        if "morse_ppo" in body and "sb3_ppo" in body:
            body["ratio_of_means"] = body["morse_ppo"]["mean"] / body["sb3_ppo"]["mean"]
        atomic_write_json(out, body)

    write()
    for _, (impl, seed, res) in imap_processes(_job, jobs, args.workers):
        done[(impl, seed)] = {"seed": seed, **res}
        write()
        print(f"{impl} seed {seed}: return {res['return']:.1f} ({res['wall_s']:.0f} s)", flush=True)
    print(Path(out).read_text())
    return 0


def add_throughput_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--epochs", type=int, default=6, help="PPO iterations timed per configuration (+1 warm-up)"
    )
    p.add_argument("--repeats", type=int, default=3, help="interleaved rounds over all configurations")
    p.add_argument("--out", default="results/throughput.json")


def _time_morse(
    method: str,
    epochs: int,
    env_workers: int = 0,
    task_name: str = "hopper-default-reward",
    env_backend: str = "local",
) -> dict[str, float]:
    """Env steps/s of ``method`` on standard Hopper-v5 (``hopper-default-reward``) or on ``hopper-hard``
    (the MuJoCo task: 100-step episodes, our terms and success; same PPO layout)."""
    from morse.envs.mujoco_tasks import mujoco_task
    from morse.trainer.trainer import Trainer

    hard = task_name == "hopper-hard"
    task = mujoco_task("hopper", "hard") if hard else hopper_default_task()
    cfg = TrainConfig(
        **{
            **_morse_config(10**9, 0, method).to_dict(),
            "env_workers": env_workers,
            "env_backend": env_backend,
        }
    )
    if hard:
        cfg = TrainConfig(
            **{
                **cfg.to_dict(),
                "task": "hopper",
                "task_kwargs": {"level": "hard"},
                "init_weights": None,
                "persistent_episodes": False,
                "grad_every": 5,
                "explore_every": 25,
            }
        )
    tr = Trainer(cfg, task)
    try:
        tr.run_epoch()  # warm-up
        t0 = time.perf_counter()
        outer = sum(tr.run_epoch()["outer_s"] for _ in range(epochs))
        wall = time.perf_counter() - t0
    finally:
        tr.runner.close()
    return {
        "task": task_name,
        "env_workers": env_workers,
        "env_backend": env_backend,
        "steps_per_s": epochs * cfg.steps_per_epoch / wall,
        "wall_s": wall,
        "epochs": epochs,
        "outer_s": outer,
        "hyper_steps": tr.log.grad_steps,
        "jumps": tr.log.jumps,
    }


def _time_sb3(epochs: int) -> dict[str, float]:
    model = _sb3_model(0)
    per = LAYOUT["n_envs"] * LAYOUT["n_steps"]
    model.learn(total_timesteps=per)  # warm-up
    t0 = time.perf_counter()
    model.learn(total_timesteps=epochs * per, reset_num_timesteps=False)
    wall = time.perf_counter() - t0
    return {"steps_per_s": epochs * per / wall, "wall_s": wall, "epochs": epochs}


def run_throughput(args: argparse.Namespace) -> int:
    """Env steps/s of each configuration, ``--repeats`` interleaved rounds (drifting load hits all alike)."""
    import torch

    torch.set_num_threads(1)
    configs: dict[str, Callable[[], dict[str, float]]] = {
        "sb3_ppo": lambda: _time_sb3(args.epochs),
        "morse_ppo_constant": lambda: _time_morse("constant", args.epochs),
        # Full MORSE against constant weights on the same task (hopper-hard).
        "hard_constant": lambda: _time_morse("constant", args.epochs, task_name="hopper-hard"),
        "morse_full": lambda: _time_morse("morse", args.epochs, task_name="hopper-hard"),
        # The same PPO with the second half of the 32 envs stepped in a worker process (second core).
        "morse_ppo_constant_env_worker": lambda: _time_morse("constant", args.epochs, env_workers=1),
        # The same PPO on Gymnasium's SyncVectorEnv / AsyncVectorEnv (one process per env).
        "morse_ppo_constant_gym_sync": lambda: _time_morse("constant", args.epochs, env_backend="gym-sync"),
        "morse_ppo_constant_gym_async": lambda: _time_morse("constant", args.epochs, env_backend="gym-async"),
    }
    rounds: dict[str, list[dict[str, float]]] = {k: [] for k in configs}
    for r in range(args.repeats):
        for name, fn in configs.items():
            rounds[name].append(fn())
            print(f"round {r}: {name} {rounds[name][-1]['steps_per_s']:.0f} steps/s", flush=True)
    res = {name: {**summarize([x["steps_per_s"] for x in rs]), "rounds": rs} for name, rs in rounds.items()}

    def ratio(a: str, b: str) -> float:
        return float(res[a]["mean"] / res[b]["mean"])

    body = {
        "command": command_line(args),
        "commit": git_commit(),
        "env": ENV_ID,
        "layout": LAYOUT,
        "torch_threads": 1,
        "epochs_per_round": args.epochs,
        "repeats": args.repeats,
        "machine": f"{platform.machine()}, {mp.cpu_count()} cores",
        "steps_per_s": res,
        "speedup_vs_sb3": ratio("morse_ppo_constant", "sb3_ppo"),
        "speedup_vs_sb3_env_worker": ratio("morse_ppo_constant_env_worker", "sb3_ppo"),
        "morse_overhead": ratio("hard_constant", "morse_full") - 1.0,
        "gym_sync_vs_local": ratio("morse_ppo_constant_gym_sync", "morse_ppo_constant"),
        "gym_async_vs_local": ratio("morse_ppo_constant_gym_async", "morse_ppo_constant"),
        # The same, from within the morse_full rounds: outer-loop time over the rest of the epoch.
        "morse_overhead_within_run": summarize(
            [x["outer_s"] / (x["wall_s"] - x["outer_s"]) for x in rounds["morse_full"]]
        ),
        "load_average_1min_at_end": os.getloadavg()[0],
    }
    atomic_write_json(args.out, body)
    print(Path(args.out).read_text())
    return 0


def add_overhead_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=50_000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default="results/overhead_cartpole.json")


def run_overhead(args: argparse.Namespace) -> int:
    """Wall time of ``constant``, ``gradient`` and ``morse`` on cartpole-mo at equal env steps."""
    import torch

    from morse.trainer.api import train

    torch.set_num_threads(1)
    methods = ("constant", "gradient", "morse")
    walls: dict[str, list[float]] = {m: [] for m in methods}
    for m in methods:  # warm-up: one-time imports and allocations must not land on the first timed method
        train("cartpole-mo", method=m, total_steps=2_000, seed=0, eval_episodes=1)
    for rep in range(args.repeats):  # interleaved, so drifting machine load hits every method alike
        for m in methods:
            t0 = time.perf_counter()
            train("cartpole-mo", method=m, total_steps=args.steps, seed=rep, eval_episodes=1)
            walls[m].append(time.perf_counter() - t0)
    base = float(np.mean(walls["constant"]))
    body = {
        "command": command_line(args),
        "commit": git_commit(),
        "task": "cartpole-mo",
        "steps": args.steps,
        "repeats": args.repeats,
        "torch_threads": 1,
        "machine": f"{platform.machine()}, {mp.cpu_count()} cores",
        "load_average_1min_at_end": os.getloadavg()[0],
        "wall_s": {m: {**summarize(w), "runs": w} for m, w in walls.items()},
        "overhead_vs_constant": {
            m: float(np.mean(w)) / base - 1.0 for m, w in walls.items() if m != "constant"
        },
    }
    atomic_write_json(args.out, body)
    print(Path(args.out).read_text())
    return 0
