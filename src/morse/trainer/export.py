"""``morse export RUN_DIR [--out FILE] [--which final|best]``: a run's reward weights as a file for stage 2.

Which weights. A finished run's *final* point (the default) is what its final policy trained under and was
evaluated with (``summary.json``'s ``final_weights`` and ``success_rate``): for ``morse`` that is the best
point the explorer saw whenever it beat the last one (the trainer returned to it at the end), else the last
weights. ``--which best`` takes the explorer's best point even when the run did not return to it. An
unfinished run (no ``summary.json``) exports the weights of its last checkpoint, and says so.

The last checkpoint is written before the trainer's final return to the best point, so the final point's
state is the checkpoint's ``best_state`` when ``summary.json`` says ``returned_to_best``, else the
checkpoint's own; its constant weights are checked against ``summary.json``'s ``final_weights``. For
state-dependent weights the file also holds the ``delta_psi`` network and the observation normalisation of
the learner at the same point (the network reads normalised observations), so
:meth:`morse.weights.exported.ExportedWeights.at` reproduces ``w(s)`` as the trainer computed it.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the command's imports wait until it runs: ``morse --help`` stays fast
    from morse.tasks.task import Task
    from morse.weights.exported import ExportedWeights
    from morse.weights.weights import RewardWeights

WHICH = ("final", "best")


def _resolve_task(config: dict[str, Any], path: Path, task: Task | str | None) -> Task:
    from morse.tasks.registry import make_task
    from morse.tasks.task import TaskError

    spec = config.get("task") if task is None else task
    try:
        return make_task(spec, **config.get("task_kwargs", {}))
    except TaskError as exc:
        raise TaskError(
            f"cannot export {path}: its task {spec!r} cannot be rebuilt ({exc}); give the task: "
            f"--task SPEC (e.g. file.py:function) or export_run(..., task=...)"
        ) from exc


def _point(
    path: Path, ckpt: dict[str, Any], summary: dict[str, Any] | None, which: str, method: str
) -> tuple[dict[str, Any], str]:
    """The trainer state (with ``"weights"`` and ``"learner"``) of the point to export, and its label."""
    if which == "best":
        if ckpt.get("best_state") is None:
            raise ValueError(
                f"{path}: the run has no best point (method {method!r} keeps none, or no success rate was "
                f"judged yet); use --which final"
            )
        return ckpt["best_state"], "best"
    if summary is None:
        return ckpt, "checkpoint"
    if summary.get("returned_to_best"):
        if ckpt.get("best_state") is None:
            raise ValueError(
                f"{path}: summary.json says returned_to_best but the checkpoint has no best_state"
            )
        return ckpt["best_state"], "final"
    return ckpt, "final"


def _weights_module(state: dict[str, Any], task: Task, path: Path, relative: bool) -> RewardWeights:
    from morse.tasks.task import TaskError
    from morse.weights.weights import RewardWeights

    sd = state["weights"]
    coef = sd["coef"]
    if coef.shape[0] != len(task.weight_names):
        raise TaskError(
            f"{path}: the checkpoint has {coef.shape[0]} weights, task {task.name!r} has {task.weight_names}"
        )
    first = sd.get("delta.0.weight")
    w = RewardWeights(
        coef.double().numpy(),
        task.bounds,
        obs_dim=0 if first is None else int(first.shape[1]),
        state_dependent=first is not None,
        hidden=32 if first is None else int(first.shape[0]),
        relative=relative,
    )
    w.load_state_dict(sd)
    return w


def _finite_or_none(x: Any) -> Any:
    return None if isinstance(x, float) and not math.isfinite(x) else x


def export_run(
    run_dir: str | Path, out: str | Path | None = None, which: str = "final", task: Task | str | None = None
) -> tuple[ExportedWeights, Path]:
    """Export a run's weights (see the module docstring for which) to a JSON file, atomically.

    Args:
        run_dir: The run directory (``config.json`` and ``checkpoint.pt``).
        out: The file (default ``RUN_DIR/weights.json``).
        which: ``"final"`` or ``"best"``.
        task: The task (a Task or a spec) when ``config.json``'s spec cannot rebuild it (e.g. a Task object
            defined in Python); its weight names must match the run's.

    Returns:
        The exported weights and the file written.

    Raises:
        FileNotFoundError: No such directory, no ``config.json`` or no checkpoint (naming the path).
        ValueError: An unreadable checkpoint or summary, no best point for ``which="best"``, a checkpoint
            and ``summary.json`` that disagree, or a task that cannot be rebuilt (each naming the path).
    """
    import numpy as np

    from morse.inner.normalize import RunningNorm
    from morse.trainer.run_dir import RunDir
    from morse.utils.io import read_json
    from morse.weights.exported import ExportedWeights, network_dict, save_weights

    if which not in WHICH:
        raise ValueError(f"which must be one of {WHICH}, got {which!r}")
    path = Path(run_dir)
    if not path.is_dir():
        raise FileNotFoundError(f"run directory {path} does not exist")
    run = RunDir(path)
    config, provenance = run.read_config(), run.read_provenance()
    ckpt = run.load_checkpoint()
    if ckpt is None:
        raise FileNotFoundError(
            f"{path} has no checkpoint ({run.checkpoint_file.name} is missing): the run stopped before its "
            f"first checkpoint, nothing to export"
        )
    summary = read_json(run.summary_file) if run.summary_file.is_file() else None
    task_obj = _resolve_task(config, path, task)
    rows = run.read_metrics()
    run_names = list(summary["final_weights"]) if summary else list(rows[-1]["weights"]) if rows else None
    if run_names is not None and run_names != task_obj.weight_names:
        raise ValueError(
            f"{path}: the run's weights are {run_names}, task {task_obj.name!r} has {task_obj.weight_names}; "
            f"give the run's own task"
        )
    try:
        state, label = _point(path, ckpt, summary, which, str(config.get("method")))
        weights = _weights_module(state, task_obj, path, config.get("state_correction") == "relative")
        obs_norm = state["learner"].get("obs_norm")
    except (KeyError, AttributeError, RuntimeError) as exc:
        raise ValueError(
            f"{run.checkpoint_file} is not a checkpoint of this code: {type(exc).__name__}: {exc}"
        ) from exc
    constant = weights.constant()
    if label == "final":
        saved = np.array([summary["final_weights"].get(n, np.nan) for n in task_obj.weight_names])
        if not np.allclose(constant, saved, rtol=0, atol=1e-6):
            raise ValueError(
                f"{path}: the checkpoint's final weights {constant.round(6).tolist()} differ from "
                f"summary.json's {saved.round(6).tolist()}; the files are from different runs"
            )
    default_norm = RunningNorm(1)
    network = (
        network_dict(weights, obs_norm, default_norm.clip, default_norm.eps)
        if weights.delta is not None
        else None
    )
    source = {
        "run_dir": str(path.resolve()),
        "method": config.get("method"),
        "algo": config.get("algo"),
        "seed": config.get("seed"),
        "epoch": int(ckpt["epoch"]),
        "env_steps": int(ckpt["log"]["env_steps"]),
        "success_rate": None if summary is None else _finite_or_none(summary.get("success_rate")),
        "commit": provenance.get("commit"),
        "code_hash": provenance.get("code_hash"),
    }
    exported = ExportedWeights(
        task_obj.name, tuple(task_obj.weight_names), constant, task_obj.bounds, label, source, network
    )
    return exported, save_weights(path / "weights.json" if out is None else out, exported)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", help="run directory (made by morse train)")
    p.add_argument("--out", default=None, metavar="FILE", help="output file (default: RUN_DIR/weights.json)")
    p.add_argument(
        "--which",
        default="final",
        choices=WHICH,
        help="final: the point the final policy trained under (default); best: the explorer's best point",
    )
    p.add_argument(
        "--task", default=None, metavar="SPEC", help="task spec, when config.json's cannot rebuild the task"
    )


def run(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(1)
    exported, out = export_run(args.run_dir, args.out, args.which, args.task)
    if exported.which == "checkpoint":
        print(
            f"warning: {args.run_dir} is unfinished (no summary.json): exported its last checkpoint "
            f"(epoch {exported.source['epoch']})",
            file=sys.stderr,
        )
    print(f"wrote {out} ({exported.which} weights of task {exported.task!r})")
    print("weights: " + ", ".join(f"{k}={v:+.4f}" for k, v in exported.items()))
    if exported.state_dependent:
        print(
            "state-dependent: the file holds the delta_psi network (the weights above are its constant "
            "part); morse.ShapedReward(env, task, morse.load_weights(FILE)) applies w(s_t) at every step"
        )
    return 0
