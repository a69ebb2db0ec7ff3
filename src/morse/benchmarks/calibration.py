"""Success criteria of the MuJoCo tasks by the paper's protocol (App. A.2), with deterministic evaluation.

``morse experiment mujoco --calibrate``: train the Oracle (the table's weights) for ``--calibration-steps``,
evaluating its deterministic (mean-action) policy on fresh episodes every ``--calibration-every`` steps;
from the final policy's 320 episodes derive the criteria so that the Oracle succeeds in >= 90 % of them:

* final ``x``: the table's threshold where the Oracle reaches it in >= 90 % of its episodes (Hopper and
  Walker2d keep the paper's 0.8 regardless: a miss there is reported, not lowered); otherwise the highest
  threshold the Oracle passes in >= 90 % (its 10th percentile, rounded down to 0.01);
* control: the per-step limit on ``||a_t||^2`` at the 95th percentile of the episodes' largest
  ``||a_t||^2`` among those passing the ``x`` criterion (rounded up to 0.001), so that it binds; a limit at
  or above the action dimension cannot bind (``ctrl_vacuous``).

Each checkpoint's episodes are then judged under the final criteria: the Oracle's success curve, and the
env steps to 80 % success that set the experiment's budget.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from morse.trainer.config import TrainConfig
from morse.utils import provenance
from morse.utils.io import atomic_write_json, command_line
from morse.utils.procs import imap_processes

#: Envs whose ``x`` threshold stays the table's (tab:definition) whatever the Oracle reaches.
KEEP_X = ("hopper", "walker2d")
FINAL_EPISODES = 320
CURVE_EPISODES = 100
PASS = 0.9


def _rollout_stats(trainer: Any, task: Any, n: int, seed: int) -> np.ndarray:
    """``[n, 3]``: (survived, final x, largest ``||a_t||^2``) of ``n`` deterministic fresh episodes."""
    from morse.envs.mujoco_tasks import EPISODE_STEPS
    from morse.inner.runner import TaskRunner
    from morse.tasks.task import Task

    stats: list[tuple[float, float, float]] = []

    def record(ep: Any) -> bool:
        survived = ep.length >= EPISODE_STEPS and not ep.terminated
        stats.append((float(survived), float(ep.infos[-1]["x_position"]), float((-ep.terms["ctrl"]).max())))
        return False

    probe = Task(
        task.name, task.make_env, task.terms, record, task.bounds, task.oracle, defaults=task.defaults
    )
    runner = TaskRunner(probe, 32, seed=10_000 + seed)
    try:
        runner.evaluate(trainer.learner.actor.mode, n, seed=seed, obs_transform=trainer.learner.transform_obs)
    finally:
        runner.close()
    return np.asarray(stats)


def criteria(env: str, stats: np.ndarray, table_x: float, act_dim: int) -> tuple[float, float]:
    """``(x_final, ctrl)`` from the final policy's episode statistics (see the module docstring)."""
    surv, xf, a2 = stats[:, 0] > 0, stats[:, 1], stats[:, 2]
    x_thr = table_x
    if env not in KEEP_X and surv.any() and np.mean(surv & (xf > table_x)) < PASS:
        x_thr = float(np.floor(np.quantile(xf[surv], round(1 - PASS, 6)) * 100) / 100)
    passing = surv & (xf > x_thr)
    pool = a2[passing] if passing.any() else a2[surv] if surv.any() else a2
    c_thr = float(np.ceil(np.quantile(pool, 0.95) * 1000) / 1000)
    return x_thr, min(c_thr, float(act_dim))


def _success(stats: np.ndarray, x_thr: float, c_thr: float) -> float:
    return float(np.mean((stats[:, 0] > 0) & (stats[:, 1] > x_thr) & (stats[:, 2] <= c_thr)))


def calibrate_one(env: str, steps: int, every: int, seed: int, run_root: str) -> dict[str, Any]:
    """Train the Oracle on ``env`` with checkpoints every ``every`` steps; the calibration.json entry."""
    import torch

    from morse.envs.mujoco_tasks import TABLE_THRESHOLDS, mujoco_task
    from morse.trainer.api import run_training
    from morse.trainer.trainer import Trainer

    torch.set_num_threads(1)
    task = mujoco_task(env, "easy", TABLE_THRESHOLDS[env])
    cfg = TrainConfig(
        **{
            **TrainConfig.task_defaults(task.defaults),
            "task": env,
            "task_kwargs": {"level": "easy"},
            "method": "oracle",
            "seed": seed,
            "total_steps": steps,
            "learner": dict(task.defaults["ppo_config"]),
            "eval_episodes": 0,
            "checkpoint_every": 10**9,
        }
    )
    out = Path(run_root) / f"calibrate_{env}_s{seed}"
    chunk = max(1, every // cfg.steps_per_epoch)
    curve: list[tuple[int, np.ndarray]] = []
    trainer = Trainer(cfg, task)
    act_dim = int(np.prod(trainer.runner.action_space.shape))
    trainer.runner.close()
    done = 0
    while done < cfg.n_epochs:
        run_training(cfg, out, task=task, resume=done > 0, progress=False, stop_after_epochs=chunk)
        done = min(cfg.n_epochs, done + chunk)
        trainer = Trainer(cfg, task)
        trainer.load_state_dict(torch.load(out / "checkpoint.pt", weights_only=False))
        n = FINAL_EPISODES if done >= cfg.n_epochs else CURVE_EPISODES
        curve.append((done * cfg.steps_per_epoch, _rollout_stats(trainer, task, n, seed)))
        trainer.runner.close()
    final = curve[-1][1]
    th = TABLE_THRESHOLDS[env]
    x_thr, c_thr = criteria(env, final, th.x_final, act_dim)
    succ_curve = [{"steps": s, "success": _success(st, x_thr, c_thr)} for s, st in curve]
    to80 = next((c["steps"] for c in succ_curve if c["success"] >= 0.8), None)
    surv, xf, a2 = final[:, 0] > 0, final[:, 1], final[:, 2]
    return {
        "env": env,
        "seed": seed,
        "steps": steps,
        "episodes": len(final),
        "deterministic": True,
        "survival_rate": float(surv.mean()),
        "final_x": {"min": float(xf.min()), "mean": float(xf.mean()), "max": float(xf.max())},
        "max_action_sq_per_episode": {
            "min": float(a2.min()),
            "mean": float(a2.mean()),
            "max": float(a2.max()),
        },
        "table": {
            "x_final": th.x_final,
            "ctrl": th.ctrl,
            "oracle_success": _success(final, th.x_final, th.ctrl),
        },
        "action_dim_max_sq": act_dim,
        "recalibrated": {
            "x_final": x_thr,
            "ctrl": c_thr,
            "ctrl_vacuous": bool(c_thr >= act_dim),
            "oracle_success": _success(final, x_thr, c_thr),
        },
        "curve": succ_curve,
        "steps_to_80": to80,
    }


def _calibrate_star(job: tuple[str, int, int, int, str]) -> dict[str, Any]:
    return calibrate_one(*job)


def calibrate(args: argparse.Namespace) -> int:
    """Calibrate each env of ``args.env`` (one worker process each) and write ``OUT/calibration.json``."""
    out = Path(args.out) / "calibration.json"
    jobs = [(env, args.calibration_steps, args.calibration_every, 0, args.runs_dir) for env in args.env]
    done = dict(imap_processes(_calibrate_star, jobs, args.workers))
    atomic_write_json(
        out,
        {
            "command": command_line(args),
            **provenance.current(),
            "versions": provenance.package_versions(),
            "deterministic": True,
            "protocol": "App. A.2 with deterministic evaluation: train the Oracle (table weights) for "
            "calibration_steps, evaluating its mean-action policy every calibration_every steps "
            f"({CURVE_EPISODES} fresh episodes; {FINAL_EPISODES} at the end); final x: the table's threshold "
            f"if >= {PASS:.0%} of the final episodes pass it (Hopper, Walker2d: always the table's), else "
            "their 10th percentile; ctrl: the 95th percentile of the per-episode max ||a||^2 of the episodes "
            "passing x (>= action dim: vacuous); the curve judges every checkpoint by the final criteria",
            "envs": [done[i] for i in range(len(jobs))],
        },
    )
    print(out.read_text())
    return 0
