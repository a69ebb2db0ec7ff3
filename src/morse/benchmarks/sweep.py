"""``morse experiment sweep``: the practitioner's alternative to MORSE, an Optuna TPE sweep over weights.

Each trial trains one PPO policy from scratch under *constant* weights suggested by Optuna's TPE sampler
(bounds of the task's level, one float per reward component) and scores it by the task's success rate on
fresh episodes. Trials of one sweep run one after another (TPE learns from the finished ones); sweeps of
different seeds run two at a time. Each sweep keeps its finished trials in a state file and every trial
checkpoints, so an interrupted sweep resumes: finished trials are replayed through ``study.ask/tell``
(the sampler's RNG advances exactly as it did, and the replayed suggestions are checked against the
stored ones) and the interrupted trial resumes from its checkpoint.

For the comparison with MORSE at equal env steps we record, per sweep, the cumulative env steps after each
trial and the first cumulative step at which a trial's training success rate (per epoch) reached 80 %.

``--search pbt`` runs Ray Tune's Population Based Training over the same weights instead
(:mod:`morse.benchmarks.pbt`); both searches share this command's results-file bookkeeping and report parts.

Provenance: each trial in the state file records its ``code_hash``; resuming a sweep whose finished trials
another code made is refused (naming the state file and both hashes). Rows carry ``commit`` and
``code_hash``, the results file ``versions`` at the top level, and adding rows to a file of other code is
refused before anything runs unless ``--allow-mixed`` (:func:`morse.benchmarks.experiment.check_append`).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from morse.benchmarks.backends import add_backend_arguments, backend_from_args, driver_expect
from morse.benchmarks.experiment import check_append, curve_rows, load_results, merge_row, resumable
from morse.benchmarks.mujoco import ENVS, ISAAC_ENVS
from morse.benchmarks.speed import first_crossing
from morse.benchmarks.sweep_report import LABEL, write_report
from morse.trainer.config import TrainConfig
from morse.utils import provenance
from morse.utils.io import atomic_write_json, command_line, read_json
from morse.utils.stats import summarize

#: The TPE-only flags and their defaults (None on the parser, so that ``--search pbt`` can refuse them).
TPE_DEFAULTS = {"trials": 4, "trial_steps": 500_000, "startup_trials": 2}
#: Where each search writes by default: ``(--out, --runs-dir)``.
DEFAULT_DIRS = {
    "tpe": ("results/mujoco_optuna", "runs/experiments/optuna"),
    "pbt": ("results/mujoco_pbt", "runs/experiments/pbt"),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    from morse.benchmarks import pbt  # imports no Ray until a PBT sweep runs

    p.add_argument(
        "--search",
        choices=["tpe", "pbt"],
        default="tpe",
        help="tpe: Optuna TPE, one PPO run per trial; pbt: Ray Tune's Population Based Training over a "
        "population of PPO runs (morse.benchmarks.pbt; the ray extra)",
    )
    p.add_argument("--env", default="hopper", choices=[*ENVS, *ISAAC_ENVS])
    p.add_argument("--level", default="hard", choices=["easy", "hard"])
    p.add_argument("--seeds", type=int, default=3, help="independent sweeps (sampler and PPO seed)")
    p.add_argument("--trials", type=int, default=None, help="tpe: trials per sweep (default 4)")
    p.add_argument(
        "--trial-steps",
        type=int,
        default=None,
        help="tpe: env steps of each trial's PPO run (default 500000)",
    )
    p.add_argument(
        "--startup-trials",
        type=int,
        default=None,
        help="tpe: random trials before TPE takes over (default 2)",
    )
    pbt.add_arguments(p)
    p.add_argument("--target", type=float, default=0.8, help="success rate whose first crossing we report")
    p.add_argument(
        "--out", default=None, help="default: results/mujoco_optuna (tpe), results/mujoco_pbt (pbt)"
    )
    p.add_argument(
        "--runs-dir",
        default=None,
        help="default: runs/experiments/optuna (tpe), runs/experiments/pbt (pbt)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help="tpe: sweeps at a time on the local backend; pbt: CPUs of the local Ray cluster (members at a "
        "time)",
    )
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="TrainConfig overrides")
    p.add_argument(
        "--compare",
        nargs="+",
        default=["results/mujoco/results.json"],
        help="experiment results files whose runs (same env and level) the report sets beside the sweep; "
        "each method is labelled with its runs' env-step budget",
    )
    p.add_argument(
        "--allow-mixed",
        action="store_true",
        help="add rows to a results file whose rows other code (code hash / commit) made",
    )
    add_backend_arguments(p)


def search_defaults(ns: argparse.Namespace, own: dict[str, Any], other: dict[str, Any]) -> None:
    """Fill ``ns``'s flags of this search with their defaults (``own``) and its ``--out`` / ``--runs-dir``;
    refuse the flags of the other search (``other``), which would be silently ignored.

    Raises:
        ValueError: A flag of the other search was given (names it).
    """
    given = [f"--{k.replace('_', '-')}" for k in other if getattr(ns, k) is not None]
    if given:
        raise ValueError(f"{', '.join(given)}: not a flag of --search {ns.search}")
    for k, v in own.items():
        if getattr(ns, k) is None:
            setattr(ns, k, v)
    out, runs_dir = DEFAULT_DIRS[ns.search]
    ns.out = ns.out or out
    ns.runs_dir = ns.runs_dir or runs_dir


def constant_config(
    args: dict[str, Any], seed: int, weights: dict[str, float], steps: int | None = None
) -> TrainConfig:
    """A constant-weights PPO run of ``steps`` env steps (default: ``args["trial_steps"]``) on the task
    ``args["env"]`` at ``args["level"]`` (None: a task without levels)."""
    from morse.tasks.registry import make_task

    task_kwargs = {} if args["level"] is None else {"level": args["level"]}
    task = make_task(args["env"], **task_kwargs)
    return TrainConfig(
        **{
            **TrainConfig.task_defaults(task.defaults),
            "task": args["env"],
            "task_kwargs": task_kwargs,
            "method": "constant",
            "seed": seed,
            "total_steps": args["trial_steps"] if steps is None else steps,
            "init_weights": weights,
            "learner": dict(task.defaults.get("ppo_config", {})),
            "checkpoint_every": 5,
            **args["overrides"],
        }
    )


def run_sweep(args: dict[str, Any], seed: int) -> dict[str, Any]:
    """One resumable sweep; returns its row ``{seed, trials: [...], best_success, ...}``."""
    import optuna
    import torch

    from morse.tasks.registry import make_task
    from morse.trainer.api import run_training

    torch.set_num_threads(1)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    task = make_task(args["env"], level=args["level"])
    lo, hi = task.bounds
    dists = {n: optuna.distributions.FloatDistribution(float(lo), float(hi)) for n in task.weight_names}
    root = Path(args["runs_dir"]) / f"{args['env']}_{args['level']}_s{seed}"
    state_path = root / "sweep_state.json"
    done: list[dict[str, Any]] = read_json(state_path)["trials"] if state_path.is_file() else []
    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=args["startup_trials"])
    study = optuna.create_study(direction="maximize", sampler=sampler)
    now = provenance.code_hash()
    for i, t in enumerate(done):  # replay: the sampler's RNG advances as it did the first time
        if t.get("code_hash", now) != now:  # trials from before code hashes were recorded: unknown
            raise ValueError(
                f"{state_path}: trial {i} was made by code_hash {t['code_hash']}, this code is {now}; one "
                f"sweep is made by one code: delete {root} to start the sweep afresh, or use another "
                "--runs-dir"
            )
        trial = study.ask(dists)
        if not np.allclose([trial.params[n] for n in task.weight_names], list(t["weights"].values())):
            raise ValueError(f"{state_path}: trial {i} does not replay (weights {t['weights']}); delete it")
        study.tell(trial, t["success_rate"])
    while len(done) < args["trials"]:
        trial = study.ask(dists)
        weights = {n: float(trial.params[n]) for n in task.weight_names}
        cfg = constant_config(args, seed, weights)
        out = root / f"trial{len(done)}"
        res = run_training(cfg, out, resume=resumable(out, cfg), progress=False)
        study.tell(trial, res.success_rate)
        done.append(
            {
                "trial": len(done),
                "weights": weights,
                "success_rate": res.success_rate,
                "env_steps": res.env_steps,
                "curve": [row[:2] for row in curve_rows(res.history)],
                "code_hash": res.code_hash,
            }
        )
        atomic_write_json(state_path, {"trials": done}, indent=None)
    cum = np.cumsum([t["env_steps"] for t in done]).tolist()
    best = int(np.argmax([t["success_rate"] for t in done]))
    return {
        "key": f"{args['env']}/{args['level']}/s{seed}",
        "env": args["env"],
        "level": args["level"],
        "seed": seed,
        "overrides": args["overrides"],
        "trials": done,
        "cumulative_env_steps": cum,
        "best_success": done[best]["success_rate"],
        "best_weights": done[best]["weights"],
        "best_so_far": np.maximum.accumulate([t["success_rate"] for t in done]).tolist(),
        "steps_to_target": first_crossing([t["curve"] for t in done], args["target"]),
    }


def _star(a: tuple[dict[str, Any], int, str]) -> dict[str, Any]:
    args, seed, commit = a
    row = run_sweep(args, seed)
    return {**row, "commit": commit, "code_hash": provenance.code_hash(), "command": args["command"]}


def run(ns: argparse.Namespace) -> int:
    from morse.benchmarks import pbt

    if ns.search == "pbt":
        search_defaults(ns, pbt.PBT_DEFAULTS, TPE_DEFAULTS)
        return pbt.run(ns)
    search_defaults(ns, TPE_DEFAULTS, pbt.PBT_DEFAULTS)
    args = {
        "env": ns.env,
        "level": ns.level,
        "trials": ns.trials,
        "trial_steps": ns.trial_steps,
        "startup_trials": ns.startup_trials,
        "target": ns.target,
        "runs_dir": ns.runs_dir,
        "overrides": TrainConfig.parse_overrides(ns.set),
        "command": command_line(ns),
    }
    backend = backend_from_args(ns)
    if ns.trials < 1 or ns.trial_steps < 1:
        raise ValueError(f"--trials and --trial-steps must be >= 1, got {ns.trials} and {ns.trial_steps}")
    path = Path(ns.out) / "results.json"
    keep = {"env", "level", "trials", "trial_steps", "startup_trials", "overrides"}
    todo = pending_seeds(ns, args, keep, path)
    commit = args["provenance"]["commit"]
    jobs = [(args, s, commit) for s in todo]
    for _, row in backend.imap(_star, jobs, ns.workers, expect=driver_expect(ns.allow_mixed)):
        row["settings"] = {k: args[k] for k in keep}
        merge_row(path, row, lambda runs: _results(runs, args))
        hit = row["steps_to_target"]
        print(f"{row['key']}: best success {row['best_success']:.2f}, steps to target {hit}")
    return finish(ns, path, lambda runs: _results(runs, args), write_report)


def pending_seeds(ns: argparse.Namespace, args: dict[str, Any], keep: set[str], path: Path) -> list[int]:
    """The sweep seeds of ``ns`` whose row in ``path`` is missing or was made with other ``keep`` settings;
    checks that this code may add rows to ``path`` (:func:`~morse.benchmarks.experiment.check_append`) and
    records this process's provenance in ``args["provenance"]``.

    Raises:
        ValueError: Mixed provenance without ``--allow-mixed``.
    """
    todo = []
    existing = load_results(path)
    for seed in range(ns.seeds):
        key = f"{ns.env}/{ns.level}/s{seed}"
        row = next((r for r in existing["runs"] if r["key"] == key), None)
        if row is None or {k: row.get("settings", {}).get(k) for k in keep} != {k: args[k] for k in keep}:
            todo.append(seed)
    redo = {f"{ns.env}/{ns.level}/s{seed}" for seed in todo}
    kept = [r for r in existing["runs"] if r["key"] not in redo]
    check_append(path, kept, ns.allow_mixed, file_versions=existing.get("versions"))
    here = provenance.current()
    args["provenance"] = {**here, "versions": provenance.package_versions()}
    print(f"{ns.seeds - len(todo)} sweeps already finished, {len(todo)} to go -> {path}")
    return todo


def finish(
    ns: argparse.Namespace,
    path: Path,
    build: Callable[[list[dict[str, Any]]], dict[str, Any]],
    report: Callable[[dict[str, Any], Path, list[dict[str, Any]]], None],
) -> int:
    """Rewrite ``path`` from its rows (``build``), then ``report(data, out, others)`` with the rows of the
    ``--compare`` files that exist, and print the table."""
    if not load_results(path)["runs"]:
        return 0
    data = merge_row(path, None, build)
    others = [r for c in map(Path, ns.compare) if c.is_file() for r in load_results(c)["runs"]]
    report(data, path.parent, others)
    print((path.parent / "table.md").read_text())
    return 0


def _results(runs: list[dict[str, Any]], args: dict[str, Any]) -> dict[str, Any]:
    """Top-level file: per-sweep rows plus summaries of best success after each trial and steps to target."""
    runs = sorted(runs, key=lambda r: (r["env"], r["level"], r["seed"]))
    summary = []
    for env, level in sorted({(r["env"], r["level"]) for r in runs}):
        group = [r for r in runs if (r["env"], r["level"]) == (env, level)]
        n_tr = min(len(r["trials"]) for r in group)
        for k in range(n_tr):
            summary.append(
                {
                    "env": env,
                    "level": level,
                    "method": LABEL,
                    "trials": k + 1,
                    "env_steps": int(np.mean([r["cumulative_env_steps"][k] for r in group])),
                    **summarize([r["best_so_far"][k] for r in group]),
                }
            )
    return {
        "command": args["command"],
        **args.get("provenance", {}),
        "target": args["target"],
        "runs": runs,
        "summary": summary,
    }
