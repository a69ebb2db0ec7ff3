"""``morse train SPEC --algo rsl-rl``: a morse task trained by rsl-rl's ``OnPolicyRunner`` with ``MorsePPO``.

The run directory is a morse run directory (``config.json`` with provenance, ``metrics.jsonl`` one row per
iteration, ``summary.json`` with the deterministic success on ``eval_episodes`` fresh episodes), plus
:data:`RUNNER_FILE` (the rsl-rl runner config it built; its presence marks an rsl-rl run for ``--resume``)
and :data:`CHECKPOINT` (rsl-rl's checkpoint with ``morse_state_dict``, written atomically every
``checkpoint_every`` iterations). rsl-rl's console log goes to ``rsl_rl.log``.

The runner config comes from the run's :class:`~morse.trainer.config.TrainConfig`: ``n_envs`` envs,
``n_steps`` steps per iteration, ``total_steps // (n_envs * n_steps)`` iterations, the task's PPO settings
(:class:`~morse.inner.ppo.PPOConfig`: learning rate, epochs, minibatches of ``batch_size``, clipping,
``gamma`` / ``gae_lambda``, entropy and value coefficients, ``desired_kl`` -> rsl-rl's adaptive schedule,
hidden widths, initial std, observation normalisation) and the outer-loop fields
(:class:`~morse.integrations.rsl_rl.MorseConfig`). rsl-rl's actor is an ELU MLP with a scalar std, as its
own configs use (ours: tanh, per-dimension log-std), so numbers differ from ``--algo ppo``'s.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rsl_rl.runners import OnPolicyRunner
from tensordict import TensorDict

from morse.inner.runner import TaskRunner
from morse.integrations.rsl_rl.config import MorseConfig
from morse.integrations.rsl_rl.task_env import TaskVecEnv
from morse.tasks.registry import make_task
from morse.tasks.task import Task
from morse.trainer.config import TrainConfig
from morse.trainer.learners import learner_config
from morse.trainer.run_dir import RunDir
from morse.utils import provenance
from morse.utils.io import atomic_write_json, read_json

#: The rsl-rl runner config of the run (marks an rsl-rl run directory).
RUNNER_FILE = "rsl_rl.json"
#: rsl-rl's checkpoint (``OnPolicyRunner.save``), with MORSE's state.
CHECKPOINT = "rsl_rl_model.pt"
MORSE_PPO = "morse.integrations.rsl_rl:MorsePPO"


def runner_config(cfg: TrainConfig, task: Task) -> dict[str, Any]:
    """The ``OnPolicyRunner`` config of a run (see the module docstring)."""
    ppo = learner_config("ppo", task, cfg.learner)
    mlp = {"hidden_dims": list(ppo.hidden), "activation": "elu", "obs_normalization": ppo.normalize_obs}
    morse_fields = {f.name for f in fields(MorseConfig)} - set(MorseConfig.OWN)
    morse = {name: getattr(cfg, name) for name in morse_fields}
    morse.update(
        critic="k-head",
        normalize_returns=ppo.normalize_returns,
        bounds=list(task.bounds),
        init_weights=cfg.init_weights,
        total_iterations=iterations(cfg),
    )
    return {
        "num_steps_per_env": cfg.n_steps,
        "max_iterations": iterations(cfg),
        "save_interval": 10**9,  # checkpoints are ours (atomic, every checkpoint_every iterations)
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "actor": {
            "class_name": "MLPModel",
            **mlp,
            "distribution_cfg": {
                "class_name": "GaussianDistribution",
                "init_std": float(math.exp(ppo.log_std_init)),
                "std_type": "scalar",
            },
        },
        "critic": {"class_name": "MLPModel", **mlp},
        "algorithm": {
            "class_name": MORSE_PPO,
            "num_learning_epochs": ppo.n_epochs,
            "num_mini_batches": max(1, cfg.steps_per_epoch // ppo.batch_size),
            "learning_rate": ppo.lr,
            "schedule": "fixed" if ppo.desired_kl is None else "adaptive",
            "desired_kl": 0.01 if ppo.desired_kl is None else ppo.desired_kl,
            "gamma": ppo.gamma,
            "lam": ppo.gae_lambda,
            "entropy_coef": ppo.ent_coef,
            "value_loss_coef": ppo.vf_coef,
            "clip_param": ppo.clip_range,
            "use_clipped_value_loss": ppo.clip_range_vf is not None,
            "max_grad_norm": ppo.max_grad_norm,
            "rnd_cfg": None,
            "symmetry_cfg": None,
            "morse": morse,
        },
    }


def iterations(cfg: TrainConfig) -> int:
    """rsl-rl iterations of the run: one per ``n_envs * n_steps`` env steps (at least one)."""
    return max(1, cfg.total_steps // cfg.steps_per_epoch)


def is_rsl_rl_run(path: str | Path) -> bool:
    """Whether ``path`` is a run directory made by ``--algo rsl-rl``."""
    return (Path(path) / RUNNER_FILE).is_file()


def train_rsl_rl(
    cfg: TrainConfig,
    out: str | Path,
    task: Task | None = None,
    resume: bool = False,
    stop_after_iterations: int | None = None,
) -> dict[str, Any]:
    """Train (or resume) a run with rsl-rl's ``OnPolicyRunner`` and ``MorsePPO``; returns its summary.

    Args:
        cfg: The run's config (``algo`` must be ``ppo``: the task's PPO settings are read).
        out: The run directory.
        task: The task (default: rebuilt from ``cfg.task``).
        resume: Continue from ``out``'s checkpoint (same config and code hash, else ValueError).
        stop_after_iterations: Stop (with a checkpoint, no summary) after this many iterations of this call.

    Raises:
        ValueError: A resume under another config or code hash, or of a run that ``--algo rsl-rl`` did not
            make.
    """
    torch.set_num_threads(1)
    if resume and Path(out, "config.json").is_file() and not is_rsl_rl_run(out):
        raise ValueError(
            f"--resume {out}: a run of --algo {cfg.algo}, not of --algo rsl-rl; resume it without --algo"
        )
    task = task if task is not None else make_task(cfg.task, **cfg.task_kwargs)
    run, made_by = RunDir(out), {**provenance.current(), "versions": provenance.package_versions()}
    train_cfg = runner_config(cfg, task)
    torch.manual_seed(cfg.seed)
    env = TaskVecEnv(task, cfg.n_envs, cfg.seed, cfg.device)
    with _quiet(run):
        runner = OnPolicyRunner(env, train_cfg, None, device=cfg.device)
    history = _open(run, cfg, train_cfg, runner, resume, made_by)
    alg, total, ran = runner.alg, iterations(cfg), 0
    with run.metrics_file.open("a") as mf:
        while alg.outer.iteration < total:
            t0 = time.perf_counter()
            with _quiet(run):
                runner.learn(1)
            row = _row(alg, cfg, time.perf_counter() - t0)
            history.append(row)
            mf.write(json.dumps(row) + "\n")
            mf.flush()
            ran += 1
            done = alg.outer.iteration
            stop = stop_after_iterations is not None and ran >= stop_after_iterations
            if done % cfg.checkpoint_every == 0 or done >= total or stop:
                _save(run, runner, made_by["code_hash"], history)
            if stop and done < total:
                env.close()
                return {}
    summary = _finish(run, cfg, task, runner, made_by)
    env.close()
    return summary


def _open(
    run: RunDir,
    cfg: TrainConfig,
    train_cfg: dict[str, Any],
    runner: OnPolicyRunner,
    resume: bool,
    made_by: dict[str, Any],
) -> list[dict[str, Any]]:
    """Load the checkpoint to resume from, or start the run's files afresh; the rows already done."""
    checkpoint = run.path / CHECKPOINT
    if resume and checkpoint.is_file():
        saved = run.read_config()
        diff = cfg.differences(saved)
        if diff:
            raise ValueError(f"--resume {run.path}: the run was made with other settings: {diff}")
        state = torch.load(checkpoint, weights_only=False)
        if state.get("code_hash") != made_by["code_hash"]:
            raise ValueError(
                f"--resume {run.path}: its checkpoint was written by code {state.get('code_hash')}, this is "
                f"{made_by['code_hash']}: resume with the code that made it"
            )
        with _quiet(run):
            runner.load(str(checkpoint))
        done = runner.alg.outer.iteration
        if state.get("morse_state_dict", {}).get("env") is None:
            warnings.warn(
                f"task {cfg.task!r}: the envs' mid-episode state could not be saved; the episodes in "
                f"progress at iteration {done} restart from fresh resets",
                RuntimeWarning,
                stacklevel=2,
            )
        history = [r for r in run.read_metrics() if r["epoch"] < done]
        run.write_metrics(history)
        return history
    run.write_config({**cfg.to_dict(), **made_by})
    atomic_write_json(run.path / RUNNER_FILE, train_cfg)
    run.write_metrics([])
    return []


def _row(alg: Any, cfg: TrainConfig, seconds: float) -> dict[str, Any]:
    """One iteration's metrics row (the keys of ``--algo ppo`` rows that apply)."""
    stats, ended = alg.last_stats, alg.env.take_ended()
    it = alg.outer.iteration - 1
    return {
        "epoch": it,
        "env_steps": (it + 1) * cfg.steps_per_epoch,
        "episodes": len(ended),
        "success_rate": float(np.mean(ended)) if ended else None,
        "perf": stats["perf"],
        "weights": stats["weights"],
        "hypergrad_norm": stats["hypergrad_norm"],
        "event": stats["event"],
        **{k: stats[k] for k in ("grad_steps", "neumann_skips", "weight_updates", "jumps", "returns")},
        "learning_rate": float(alg.learning_rate),
        "epoch_s": seconds,
    }


def _save(run: RunDir, runner: OnPolicyRunner, code_hash: str, history: list[dict[str, Any]]) -> None:
    """rsl-rl's checkpoint (with the code hash), atomically, and the metrics that match it."""
    path = run.path / CHECKPOINT
    tmp = path.with_name(path.name + ".tmp")
    saved = runner.alg.save()
    saved["iter"], saved["infos"], saved["code_hash"] = runner.current_learning_iteration, None, code_hash
    torch.save(saved, tmp)
    os.replace(tmp, path)
    run.write_metrics(history)


def _finish(
    run: RunDir, cfg: TrainConfig, task: Task, runner: OnPolicyRunner, made_by: dict[str, Any]
) -> dict[str, Any]:
    """Back to the best point where the method keeps one; deterministic success; ``summary.json``."""
    alg = runner.alg
    returned = alg.finish()
    names = alg.names
    final = dict(zip(names, map(float, alg.outer.weights.constant()), strict=True))
    initial = dict(zip(names, map(float, alg.outer.init_weights), strict=True))
    success = evaluate(task, runner, cfg) if cfg.eval_episodes > 0 else float("nan")
    summary = {
        "task": task.name,
        "method": cfg.method,
        "algo": "rsl-rl",
        "seed": cfg.seed,
        "final_weights": final,
        "initial_weights": initial,
        "success_rate": success,
        "eval_episodes": cfg.eval_episodes,
        "returned_to_best": returned,
        "env_steps": alg.outer.iteration * cfg.steps_per_epoch,
        "jumps": alg.outer.log.jumps,
        "returns": alg.outer.log.returns,
        "neumann_skips": alg.outer.log.neumann_skips,
        **made_by,
    }
    run.write_summary(summary)
    return summary


def policy_act(runner: OnPolicyRunner, device: str = "cpu") -> Callable[[torch.Tensor], torch.Tensor]:
    """rsl-rl's deterministic policy (the Gaussian's mean, observation normalisation frozen) as
    ``obs [m, D] -> actions [m, A]``, the form :meth:`morse.inner.runner.TaskRunner.evaluation_episodes`
    takes."""
    policy = runner.get_inference_policy(device)

    @torch.no_grad()
    def act(obs: torch.Tensor) -> torch.Tensor:
        return policy(TensorDict({"policy": obs}, batch_size=[obs.shape[0]]))

    return act


def load_policy(
    run_dir: str | Path, task: Task | None = None, device: str = "cpu"
) -> Callable[[torch.Tensor], torch.Tensor]:
    """The deterministic policy of an ``--algo rsl-rl`` run directory's checkpoint (:func:`policy_act`).

    Raises:
        FileNotFoundError: ``run_dir`` is not an rsl-rl run directory, or has no checkpoint yet.
    """
    run = RunDir(run_dir)
    if not is_rsl_rl_run(run.path) or not (run.path / CHECKPOINT).is_file():
        raise FileNotFoundError(f"{run.path}: no {RUNNER_FILE} and {CHECKPOINT} (not an --algo rsl-rl run?)")
    cfg = TrainConfig.from_dict(run.read_config())
    task = task if task is not None else make_task(cfg.task, **cfg.task_kwargs)
    env = TaskVecEnv(task, cfg.n_envs, cfg.seed, device)
    try:
        with _quiet(run):
            runner = OnPolicyRunner(env, read_json(run.path / RUNNER_FILE), None, device=device)
            runner.load(str(run.path / CHECKPOINT))
    finally:
        env.close()
    return policy_act(runner, device)


def evaluate(task: Task, runner: OnPolicyRunner, cfg: TrainConfig) -> float:
    """Success of rsl-rl's deterministic policy on ``cfg.eval_episodes`` fresh episodes, one per env slot
    per round (:meth:`morse.inner.runner.TaskRunner.evaluation_episodes`)."""
    evaluator = TaskRunner(task, min(cfg.n_envs, cfg.eval_episodes), cfg.seed, device=cfg.device)
    try:
        return evaluator.evaluate(policy_act(runner, cfg.device), cfg.eval_episodes, cfg.seed)
    finally:
        evaluator.close()
        runner.alg.train_mode()


@contextlib.contextmanager
def _quiet(run: RunDir) -> Any:
    """rsl-rl prints its models and a block per iteration: into ``rsl_rl.log`` of the run directory."""
    with (run.path / "rsl_rl.log").open("a") as log, contextlib.redirect_stdout(log):
        yield


def run(args: Any) -> int:
    """``morse train SPEC --algo rsl-rl ...`` / ``morse train --resume DIR`` of an rsl-rl run."""
    from morse.trainer.cli import config_from_args, print_result

    cfg, task, out, resume = config_from_args(args)
    summary = train_rsl_rl(cfg, out, task, resume=resume)
    print_result(out, summary["final_weights"], summary["success_rate"], cfg.eval_episodes)
    return 0
