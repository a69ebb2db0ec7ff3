"""``morse.train``: run (or resume) a training job in a run directory and return its result."""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from morse.tasks.registry import make_task, portable_spec
from morse.tasks.task import Task
from morse.trainer.config import TrainConfig
from morse.trainer.run_dir import RunDir
from morse.trainer.trainer import Trainer
from morse.utils import provenance


@dataclass
class TrainResult:
    """What :func:`train` returns.

    Attributes:
        weights: Final constant weights by name.
        initial_weights: Initial weights by name.
        best_weights: Weights of the best point the explorer saw (= ``weights`` without exploration).
        success_rate: Success of the final policy over ``eval_episodes`` fresh episodes.
        history: Per-epoch metrics rows.
        run_dir: The run directory.
        env_steps: Training environment steps.
        wall_s: Wall time of this call.
        code_hash: :func:`morse.utils.provenance.code_hash` of the code that ran (every call of a resumed
            run: resuming under other code is refused).
    """

    weights: dict[str, float]
    initial_weights: dict[str, float]
    best_weights: dict[str, float]
    success_rate: float
    history: list[dict[str, Any]]
    run_dir: Path
    env_steps: int
    wall_s: float
    code_hash: str = ""


def _tb_writer(run: RunDir, enabled: bool) -> Any:
    if not enabled:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as exc:
        raise ImportError("TensorBoard logging needs: pip install 'morse-rl[tensorboard]'") from exc
    return SummaryWriter(str(run.path / "tb"))


def _tb_log(writer: Any, row: dict[str, Any]) -> None:
    step = row["env_steps"]
    for key in ("success_rate", "perf", "hypergrad_norm"):
        if row.get(key) is not None:
            writer.add_scalar(f"rollout/{key}", row[key], step)
    for n, v in row["weights"].items():
        writer.add_scalar(f"weights/{n}", v, step)
    for n, v in row["terms"].items():
        if v is not None:
            writer.add_scalar(f"terms/{n}", v, step)


def _check_same_config(run: RunDir, config: TrainConfig) -> None:
    """Resuming under another configuration would mix two runs: refuse, naming the fields that differ."""
    if not run.config_file.is_file():
        return
    saved = run.read_config()
    diff = config.differences(saved)
    if diff:
        now = config.to_dict()
        details = ", ".join(f"{k}: {saved.get(k)!r} -> {now.get(k)!r}" for k in diff)
        raise ValueError(f"cannot resume {run.path}: it was started with another config ({details})")


def _check_same_code(run: RunDir, state: dict[str, Any]) -> None:
    """Resuming under other code would mix two versions of the code in one run: refuse, naming the run
    directory, both code hashes and what to do. The hash is the checkpoint's (``code_hash``), else
    ``config.json``'s; a run that recorded neither (made before code hashes were) is refused too."""
    saved = run.read_provenance()
    made_by = state.get("code_hash") or saved.get("code_hash")
    now = provenance.code_hash()
    if made_by == now:
        return
    made = made_by or "unknown (the run predates code hashes)"
    commit = saved.get("commit", "unknown")
    raise ValueError(
        f"cannot resume {run.path}: its checkpoint was made by code_hash {made} (commit {commit}), this code "
        f"is code_hash {now}; resuming would mix two versions of the code in one run. Start it afresh in a "
        f"new run directory (e.g. --out {run.path}-{now}), or resume it from a checkout of commit {commit}."
    )


def run_training(
    config: TrainConfig,
    out: str | Path | None = None,
    task: Task | None = None,
    resume: bool = False,
    progress: bool = True,
    stop_after_epochs: int | None = None,
) -> TrainResult:
    """Train (or resume) and write the run directory.

    Args:
        config: Run configuration.
        out: Run directory (default: a new temporary directory).
        task: A Task object (when the spec in ``config`` cannot rebuild it, e.g. a lambda-defined task).
        resume: Continue from ``out``'s last checkpoint.
        progress: Show a progress bar.
        stop_after_epochs: Stop (with a checkpoint) after this many epochs of this call: for tests of
            interruption; the run then is incomplete and returns NaN success.

    Raises:
        ValueError: ``resume`` of a run directory made under another config or another code hash
            (:func:`morse.utils.provenance.code_hash`; stored in ``config.json`` and every checkpoint).
    """
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    run = RunDir(out if out is not None else tempfile.mkdtemp(prefix="morse-run-"))
    trainer = Trainer(config, task)
    made_by = {**provenance.current(), "versions": provenance.package_versions()}
    history = _open_run(run, config, trainer, resume, made_by)
    _train_epochs(run, config, trainer, history, made_by["code_hash"], progress, stop_after_epochs)
    names = trainer.names
    initial = dict(zip(names, map(float, trainer.init_weights), strict=True))
    if trainer.epoch < config.n_epochs:  # stopped early: no final evaluation, no summary
        weights = trainer.weights_dict()
        return TrainResult(
            weights, initial, weights, float("nan"), history, run.path, trainer.log.env_steps,
            time.perf_counter() - t0, made_by["code_hash"],
        )  # fmt: skip
    summary = _finish_run(config, trainer, initial)
    summary["wall_s"] = time.perf_counter() - t0
    run.write_summary({**summary, **made_by})
    trainer.runner.close()
    return TrainResult(
        summary["final_weights"], initial, summary["best_weights"], summary["success_rate"], history,
        run.path, trainer.log.env_steps, summary["wall_s"], made_by["code_hash"],
    )  # fmt: skip


def _open_run(
    run: RunDir, config: TrainConfig, trainer: Trainer, resume: bool, made_by: dict[str, Any]
) -> list[dict[str, Any]]:
    """Load the checkpoint to resume from (same config, same code) or start the run's files afresh.

    Returns:
        The metrics rows of the epochs already done (empty for a fresh run).
    """
    if resume:
        _check_same_config(run, config)
        state = run.load_checkpoint()
        if state is not None:
            _check_same_code(run, state)
            state.pop("code_hash", None)
            trainer.load_state_dict(state)
            history = [r for r in run.read_metrics() if r["epoch"] < trainer.epoch]
            run.write_metrics(history)
            return history
    # A fresh run (or a resume with no checkpoint yet: it starts over).
    run.write_config({**config.to_dict(), **made_by})
    run.write_metrics([])
    return []


def _progress_bar(config: TrainConfig, trainer: Trainer, progress: bool) -> Any:
    """A tqdm bar over env steps (None without ``progress``; silent when stderr is not a terminal)."""
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(
        total=config.n_epochs * config.steps_per_epoch,
        initial=trainer.epoch * config.steps_per_epoch,
        unit="step",
        desc=f"{trainer.task.name} {config.method}",
        leave=False,
        mininterval=0.5,
        disable=None,
    )


def _train_epochs(
    run: RunDir,
    config: TrainConfig,
    trainer: Trainer,
    history: list[dict[str, Any]],
    code_hash: str,
    progress: bool,
    stop_after_epochs: int | None,
) -> None:
    """Run the remaining epochs: each row appended to ``history`` and the metrics file as it comes,
    checkpoints every ``checkpoint_every`` epochs, at the end and where ``stop_after_epochs`` stops."""
    writer = _tb_writer(run, config.tensorboard)
    bar = _progress_bar(config, trainer, progress)
    ran = 0
    with run.metrics_file.open("a") as mf:
        while trainer.epoch < config.n_epochs:
            row = trainer.run_epoch()
            history.append(row)
            mf.write(json.dumps(row) + "\n")
            mf.flush()
            if writer is not None:
                _tb_log(writer, row)
            if bar is not None:
                bar.update(config.steps_per_epoch)
                w = " ".join(f"{k}={v:.2f}" for k, v in row["weights"].items())
                perf = row["perf"] if row["perf"] is None else round(row["perf"], 2)
                bar.set_postfix_str(f"success={perf} {w}")
            ran += 1
            last = trainer.epoch >= config.n_epochs
            stop = stop_after_epochs is not None and ran >= stop_after_epochs
            if trainer.epoch % config.checkpoint_every == 0 or last or stop:
                run.save_checkpoint({**trainer.state_dict(), "code_hash": code_hash})
            if stop and not last:
                break
    if bar is not None:
        bar.close()
    if writer is not None:
        writer.close()


def _finish_run(config: TrainConfig, trainer: Trainer, initial: dict[str, float]) -> dict[str, Any]:
    """Return to the best point if the method does, evaluate the final policy; the run's summary."""
    returned = trainer.finish()
    best = trainer.explorer.best.x if trainer.explorer is not None else None
    final = trainer.weights_dict()
    best_weights = final if best is None else dict(zip(trainer.names, map(float, best), strict=True))
    success = trainer.evaluate() if config.eval_episodes > 0 else float("nan")
    return {
        "task": trainer.task.name,
        "method": config.method,
        "algo": config.algo,
        "seed": config.seed,
        "final_weights": final,
        "best_weights": best_weights,
        "initial_weights": initial,
        "success_rate": success,
        "eval_episodes": config.eval_episodes,
        "returned_to_best": returned,
        "env_steps": trainer.log.env_steps,
        "jumps": trainer.log.jumps,
        "returns": trainer.log.returns,
        "neumann_skips": trainer.log.neumann_skips,
        "frozen_steps": trainer.log.frozen_steps,
    }


def train(
    task: str | Task,
    method: str = "morse",
    algo: str | None = None,
    total_steps: int | None = None,
    seed: int = 0,
    out: str | Path | None = None,
    init_weights: dict[str, float] | None = None,
    progress: bool = False,
    **config: Any,
) -> TrainResult:
    """Learn reward weights for ``task`` and train a policy with them.

    Args:
        task: A :class:`~morse.Task`, a registered name (``"cartpole-mo"``) or ``"file.py:function"``.
        method: One of :data:`morse.trainer.config.METHODS` (default ``morse``).
        algo: ``reinforce`` or ``ppo`` (default: the task's).
        total_steps: Training environment steps (default: the task's, else 200k).
        seed: Seeds everything.
        out: Run directory (default: a temporary one).
        init_weights: Initial weights by name (default: uniform in the bounds).
        progress: Show a progress bar.
        **config: Any other :class:`~morse.trainer.config.TrainConfig` field (``task_kwargs``, ``n_envs``,
            ``explore_every``, ``learner={...}`` ...).

    Returns:
        A :class:`TrainResult`.
    """
    task_kwargs = config.pop("task_kwargs", {})
    task_obj = task if isinstance(task, Task) else make_task(task, **task_kwargs)
    kw = {**TrainConfig.task_defaults(task_obj.defaults), **config}
    if algo is not None:
        kw["algo"] = algo
    if total_steps is not None:
        kw["total_steps"] = total_steps
    cfg = TrainConfig(
        task=portable_spec(task) if isinstance(task, str) else task_obj.name,
        task_kwargs=task_kwargs,
        method=method,
        seed=seed,
        init_weights=init_weights,
        **kw,
    )
    return run_training(cfg, out, task=task_obj, progress=progress)
