"""Does our PPO learn what Stable-Baselines3's PPO learns from the same shaped reward? (issue 14, item 3)

``morse bench ppo-vs-sb3 --task SPEC [--task SPEC ...] --seeds 0 1 2 --steps N --out results/ppo_parity``
trains, per task and seed,

* ``morse_ppo``: our PPO with constant weights (``method="oracle"``: the task's oracle weights), through
  :func:`morse.trainer.api.run_training`, episodes persisting across rollouts (as SB3's do);
* ``sb3_ppo``: SB3 PPO (:func:`morse.benchmarks.ppo_reference.sb3_ppo`) on
  :class:`morse.integrations.gymnasium.ShapedReward` of the same task and weights, i.e. the same reward;
* ``rsl_rl_ppo`` (``--impls``; the ``rsl-rl`` extra): rsl-rl's own PPO in its ``OnPolicyRunner``
  (:func:`morse.integrations.rsl_rl.train.train_rsl_rl`, ``method="oracle"``, the same layout; its actor is
  rsl-rl's: ELU, one std for all action dimensions);

with the same layout on both sides (``n_envs``, ``n_steps``, minibatch, epochs, lr, gamma, GAE lambda,
clipping, observation normalisation, 64x64 tanh actor and critic, orthogonal init; taken from the task's
defaults and PPO's defaults, overridable with ``--set KEY=VALUE``), then scores both the same way, by our
own evaluation (not the trainer's): the **deterministic** policy (mean action; arg-max for Discrete) on
``--eval-episodes`` fresh episodes, one per env slot (SB3's ``evaluate_policy`` convention: no slot
contributes a second, shorter episode), with observation statistics frozen; the episodes' seeds depend on
the training seed only, so both implementations meet the same initial states. Reported per implementation:
success rate and mean shaped return (per seed, their mean over seeds and a bootstrap 95 % CI), and per task
the ratio of the mean success rates, ours over SB3's (the issue's target: >= 0.9).

Without ``--task`` the command is the older Hopper-v5 comparison (:func:`morse.benchmarks.ppo_reference.
run_vs`: default reward, score = training return; there ``--seeds N`` counts seeds ``0 .. N-1``). With
``--task``, ``--seeds`` lists seed values.

The results file (``OUT/results.json``, or ``OUT`` itself when it ends in ``.json``) is rewritten
atomically after every run; rerunning the command skips finished ``(task, implementation, seed)`` runs, and
refuses (naming the field) to mix runs of another budget, layout, weights or evaluation into a task's entry,
and runs of another code into the file (:func:`morse.benchmarks.experiment.check_append`; ``--allow-mixed``
adds them anyway and the file says ``"mixed"``). Every run row carries ``commit`` and ``code_hash``.
Tasks of earlier commands stay in the file, so tasks can be added one command at a time. The runs themselves:
:mod:`morse.benchmarks.ppo_parity_runs`.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import platform
from pathlib import Path
from typing import Any

from morse.benchmarks.experiment import check_append
from morse.benchmarks.parity_layout import (
    parse_sets,
    resolve_task,
    task_layout,
    task_weights,
)
from morse.benchmarks.ppo_parity_runs import run_job
from morse.utils import provenance
from morse.utils.io import atomic_write_json, command_line, read_json
from morse.utils.procs import imap_processes
from morse.utils.stats import summarize

IMPLS = ("morse_ppo", "sb3_ppo", "rsl_rl_ppo")
#: What runs without ``--impls`` (rsl-rl is an extra of its own, not in ``all``).
DEFAULT_IMPLS = ("morse_ppo", "sb3_ppo")
#: Keys of a task entry that must match for its stored runs to be reused.
_MATCH = ("steps", "layout", "weights", "eval_episodes")


# ------------------------------------------------------------------------------------------- results file
def _impl_summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    runs = sorted(runs, key=lambda r: r["seed"])
    out: dict[str, Any] = {"seeds": [r["seed"] for r in runs]}
    for key in ("success", "return"):
        vals = [float(r[key]) for r in runs]
        out[key] = {**summarize(vals), "values": vals}
    out["runs"] = runs
    return out


def _entry(spec: str, meta: dict[str, Any], runs: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    entry: dict[str, Any] = {"task": spec, **meta}
    for impl in IMPLS:
        if runs.get(impl):
            entry[impl] = _impl_summary(runs[impl])
    for ref, suffix in (("sb3_ppo", ""), ("rsl_rl_ppo", "_rsl_rl")):
        if "morse_ppo" not in entry or ref not in entry:
            continue
        ours, theirs = entry["morse_ppo"]["success"]["mean"], entry[ref]["success"]["mean"]
        entry[f"success_ratio{suffix}"] = ours / theirs if theirs > 0 else None
        common = sorted(set(entry["morse_ppo"]["seeds"]) & set(entry[ref]["seeds"]))
        if common:
            by = {impl: {r["seed"]: r for r in entry[impl]["runs"]} for impl in ("morse_ppo", ref)}
            diff = [by["morse_ppo"][s]["success"] - by[ref][s]["success"] for s in common]
            entry[f"paired_success_diff{suffix}"] = {**summarize(diff), "seeds": common}
    return entry


def results_path(out: str | Path) -> Path:
    """``OUT/results.json``, or ``OUT`` itself when it names a ``.json`` file."""
    out = Path(out)
    return out if out.suffix == ".json" else out / "results.json"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--task",
        action="extend",
        nargs="+",
        default=None,
        metavar="SPEC",
        help="task spec NAME[:key=value,...] (e.g. pendulum-mo, hopper:level=hard); repeatable. Without "
        "--task: the older standard-Hopper-v5 comparison (morse.benchmarks.ppo_reference)",
    )
    p.add_argument(
        "--steps", type=int, default=None, help="env steps per run (default: the task's; Hopper: 1M)"
    )
    p.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=None,
        help="with --task: seed values (default 0 1 2); without: one count N, seeds 0..N-1 (default 3)",
    )
    p.add_argument(
        "--impls",
        nargs="+",
        choices=IMPLS,
        default=list(DEFAULT_IMPLS),
        help="with --task: which PPOs to run (rsl_rl_ppo needs the rsl-rl extra)",
    )
    p.add_argument(
        "--eval-episodes", type=int, default=None, help="with --task: deterministic eval episodes (100)"
    )
    p.add_argument(
        "--set",
        nargs="*",
        default=None,
        metavar="KEY=VALUE",
        help="with --task: layout overrides for every task (n_envs, n_steps, batch_size, lr, gamma, ...)",
    )
    p.add_argument("--runs-dir", default=None, help="with --task: our PPO's run dirs (runs/ppo_parity)")
    p.add_argument(
        "--out",
        default=None,
        help="with --task: folder of results.json or a .json file (results/ppo_parity); "
        "without: results/ppo_vs_sb3.json",
    )
    p.add_argument("--workers", type=int, default=None, help="parallel runs (with --task default 1, else 2)")
    p.add_argument(
        "--allow-mixed",
        action="store_true",
        help="with --task: add runs of this code to a results file whose runs another code made",
    )


def run(args: argparse.Namespace) -> int:
    """``morse bench ppo-vs-sb3``: the task parity benchmark with ``--task``, else the Hopper one."""
    if not args.task:
        return _run_hopper(args)
    return run_parity(args)


def _run_hopper(args: argparse.Namespace) -> int:
    from morse.benchmarks.ppo_reference import run_vs

    only_parity = [
        flag
        for flag, value in (
            ("--eval-episodes", args.eval_episodes),
            ("--set", args.set),
            ("--runs-dir", args.runs_dir),
            ("--allow-mixed", args.allow_mixed or None),
        )
        if value is not None
    ]
    if only_parity or list(args.impls) != list(DEFAULT_IMPLS):
        raise ValueError(f"{', '.join(only_parity) or '--impls'} needs --task (the parity benchmark)")
    if args.seeds is not None and len(args.seeds) != 1:
        raise ValueError(
            f"without --task, --seeds is one count (seeds 0..N-1), got {args.seeds}; "
            f"give --task SPEC for a list of seed values"
        )
    ns = argparse.Namespace(**vars(args))
    ns.steps = 1_000_000 if args.steps is None else args.steps
    ns.seeds = 3 if args.seeds is None else args.seeds[0]
    ns.out = "results/ppo_vs_sb3.json" if args.out is None else args.out
    ns.workers = 2 if args.workers is None else args.workers
    return run_vs(ns)


def run_parity(args: argparse.Namespace) -> int:
    """Train and evaluate every missing ``(task, impl, seed)``; rewrite the results file after each."""
    seeds = [0, 1, 2] if args.seeds is None else list(dict.fromkeys(args.seeds))
    eval_episodes = 100 if args.eval_episodes is None else int(args.eval_episodes)
    if eval_episodes < 1:
        raise ValueError(f"--eval-episodes must be >= 1, got {eval_episodes}")
    overrides = parse_sets(args.set or [])
    out = results_path("results/ppo_parity" if args.out is None else args.out)
    runs_dir = Path("runs/ppo_parity" if args.runs_dir is None else args.runs_dir)
    workers = 1 if args.workers is None else int(args.workers)
    data = read_json(out) if out.is_file() else {}
    entries: dict[str, dict[str, Any]] = {e["task"]: e for e in data.get("tasks", [])}
    metas: dict[str, dict[str, Any]] = {}
    runs: dict[str, dict[str, list[dict[str, Any]]]] = {}
    jobs: list[tuple[str, str, int, int, dict[str, Any], dict[str, Any]]] = []
    command = command_line(args)
    for spec in dict.fromkeys(args.task):
        task, _, _ = resolve_task(spec)
        steps = int(task.defaults.get("total_steps", 200_000)) if args.steps is None else int(args.steps)
        if steps < 1:
            raise ValueError(f"--steps must be >= 1, got {steps}")
        meta = {
            "name": task.name,
            "steps": steps,
            "layout": task_layout(task, overrides),
            "weights": task_weights(task),
            "eval_episodes": eval_episodes,
            "episode_steps": task.defaults.get("episode_steps"),
            "command": command,
        }
        old = entries.get(spec)
        if old is not None:
            for key in _MATCH:
                if json.dumps(old.get(key), sort_keys=True) != json.dumps(meta[key], sort_keys=True):
                    raise ValueError(
                        f"{out} holds task {spec!r} with {key} {old.get(key)!r}, this command has "
                        f"{meta[key]!r}; use another --out (or the same settings) to keep runs comparable"
                    )
            meta["command"] = old.get("command", command)
        metas[spec] = meta
        runs[spec] = {impl: list(old.get(impl, {}).get("runs", [])) if old else [] for impl in IMPLS}
        cfg = {"weights": meta["weights"], "eval_episodes": eval_episodes, "runs_dir": str(runs_dir)}
        for seed in seeds:
            for impl in args.impls:
                if not any(r["seed"] == seed for r in runs[spec][impl]):
                    jobs.append((spec, impl, seed, steps, meta["layout"], cfg))

    kept = [
        {"key": f"{e['task']}/{impl}/s{r['seed']}", **r}
        for e in entries.values()
        for impl in IMPLS
        for r in (runs[e["task"]][impl] if e["task"] in runs else e.get(impl, {}).get("runs", []))
    ]
    mixed = check_append(out, kept, args.allow_mixed, file_versions=data.get("versions")) if jobs else None
    # The file's top-level commit / code_hash are those of the last command that added runs.

    def write() -> None:
        for spec in metas:
            entries[spec] = _entry(spec, metas[spec], runs[spec])
        body = {
            "command": command,
            **provenance.current(),
            "versions": provenance.package_versions(),
            "machine": f"{platform.machine()}, {mp.cpu_count()} cores",
            "torch_threads": 1,
            "evaluation": "deterministic policy (mean action / arg-max), one fresh episode per env slot, "
            "observation statistics frozen; same reset seeds for both implementations",
            "tasks": list(entries.values()),
        }
        if mixed is not None and mixed["mixed"]:
            body["mixed"] = mixed["reasons"]
        elif data.get("mixed"):
            body["mixed"] = data["mixed"]
        atomic_write_json(out, body)

    if not jobs:
        print(f"{out}: every requested run is there; nothing to do")
        return 0
    write()
    for _, row in imap_processes(run_job, jobs, workers):
        spec = row["task"]
        runs[spec][row["impl"]].append({k: v for k, v in row.items() if k not in ("task", "impl")})
        write()
        print(
            f"{row['task']} {row['impl']} seed {row['seed']}: success {row['success']:.2f}, "
            f"return {row['return']:.1f} ({row['wall_s']:.0f} s)",
            flush=True,
        )
    print(f"wrote {out}")
    return 0
