"""``morse experiment dr``: stage 2 under domain randomisation, Oracle weights against MORSE's (issue 16).

The paper's two-stage pipeline (App. "Applying MORSE to real-world robotic training"): stage 1 learns the
reward weights without randomisation, stage 2 trains the final policy under domain randomisation with them.
This module is the command: its arguments, the stage-1 inputs, the plan of runs and the results file. Stage 1
is not run here: its runs are the MORSE run directories of ``morse experiment mujoco`` (``--stage1 DIR ...``,
one per seed, each seed read from its ``config.json``), exported with :func:`morse.trainer.export.export_run`
(``--which final|best``). Stage 2 is one run per seed and weight source (``Oracle``: the task's oracle
weights; ``MORSE``: that seed's exported weights, state-dependent ``w(s)`` included), trained, checkpointed
and evaluated by :mod:`morse.benchmarks.dr_stage2`; :mod:`morse.benchmarks.dr_report` writes the summary
and ``table.md``. Finished rows of ``results.json`` are skipped; a finished row of other settings (steps,
layout, ranges, episodes, weights) is refused, naming the field. Provenance: rows carry ``commit``,
``code_hash``, ``versions`` and the stage-1 run's own commit and code hash; as ``morse experiment mujoco``,
uncommitted code, or rows of other code in the results file, are refused before anything trains unless
``--allow-mixed`` (:func:`morse.benchmarks.experiment.check_append`), and so are stage-1 runs of uncommitted
code.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from morse.benchmarks.backends import add_backend_arguments, backend_from_args, driver_expect
from morse.benchmarks.dr_report import summary_rows, write_report
from morse.benchmarks.dr_stage2 import EVAL_SEED_STRIDE, _error_row, run_stage2
from morse.benchmarks.experiment import check_append, load_results, merge_row
from morse.benchmarks.mujoco import ENVS
from morse.envs.domain_randomization import DEFAULT_DAMPING, DEFAULT_FRICTION, DEFAULT_MASS
from morse.utils import provenance
from morse.utils.io import command_line, read_json
from morse.utils.procs import WorkerDied

SOURCES = ("Oracle", "MORSE")
#: Settings that must match for a finished row (or a run directory's checkpoint) to be reused.
SETTINGS = ("steps", "layout", "ranges", "eval_episodes", "weights")


# ------------------------------------------------------------------------------------------- arguments
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", default="hopper", choices=ENVS)
    p.add_argument("--level", default="hard", choices=["easy", "hard"])
    p.add_argument(
        "--stage1",
        nargs="+",
        default=[],
        metavar="DIR",
        help="stage-1 MORSE run directories (runs of morse experiment mujoco, one per seed)",
    )
    p.add_argument(
        "--which",
        default="final",
        choices=["final", "best"],
        help="which weights of each stage-1 run (morse export --which)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=None,
        help="stage-2 seeds (default: the stage-1 runs' seeds); seed s uses the stage-1 run of seed s",
    )
    p.add_argument(
        "--sources", nargs="+", default=list(SOURCES), choices=SOURCES, help="weight sources to train"
    )
    p.add_argument("--steps", type=int, default=None, help="stage-2 env steps per run (default: task budget)")
    p.add_argument("--mass", type=float, nargs=2, default=DEFAULT_MASS, metavar=("LO", "HI"))
    p.add_argument("--friction", type=float, nargs=2, default=DEFAULT_FRICTION, metavar=("LO", "HI"))
    p.add_argument("--damping", type=float, nargs=2, default=DEFAULT_DAMPING, metavar=("LO", "HI"))
    p.add_argument("--eval-episodes", type=int, default=100, help="per evaluation (randomised, nominal)")
    p.add_argument(
        "--checkpoint-every", type=int, default=200_000, help="env steps between a run's checkpoints"
    )
    p.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="PPO layout overrides (n_envs, n_steps, batch_size, n_epochs, lr, ...; as ppo-vs-sb3 --set)",
    )
    p.add_argument("--out", default="results/dr")
    p.add_argument("--runs-dir", default="runs/experiments/dr")
    p.add_argument("--workers", type=int, default=2, help="runs at a time on the local backend")
    p.add_argument(
        "--report-only", action="store_true", help="run nothing: rewrite table.md from OUT/results.json"
    )
    p.add_argument(
        "--allow-mixed",
        action="store_true",
        help="accept uncommitted code, rows of other code in the results file, or stage-1 runs of "
        "uncommitted code (the report then says it is mixed)",
    )
    add_backend_arguments(p)


# ------------------------------------------------------------------------------------------- stage 1
def read_stage1(
    dirs: list[str], env: str, level: str, which: str, export_dir: Path, allow_mixed: bool = False
) -> dict[int, dict[str, Any]]:
    """Check the stage-1 run directories and export their weights; ``seed -> stage-1 record``.

    Args:
        dirs: Run directories (``config.json``, ``checkpoint.pt``, ``summary.json``).
        env: The experiment's env; every run must be of it.
        level: Its level.
        which: ``"final"`` or ``"best"`` (:func:`morse.trainer.export.export_run`).
        export_dir: Where the weight files are written (``<env>_<level>_s<seed>_<which>.json``).
        allow_mixed: Accept stage-1 runs of uncommitted code.

    Returns:
        Per seed: ``run_dir``, ``method``, ``seed``, ``which``, ``commit``, ``code_hash``, ``success_rate``,
        ``env_steps``, ``weights_file`` and ``weights`` (constant, by name).

    Raises:
        FileNotFoundError: A directory that does not exist, or a run without a checkpoint (naming it).
        ValueError: Not a run directory, a run of another env, level or method, an unfinished run, two runs
            of one seed, or (without ``allow_mixed``) a run of uncommitted code; each naming the path.
    """
    from morse.trainer.export import export_run

    out: dict[int, dict[str, Any]] = {}
    for d in dirs:
        path = Path(d)
        if not path.is_dir():
            raise FileNotFoundError(f"--stage1 {path}: no such directory")
        if not (path / "config.json").is_file():
            raise ValueError(f"--stage1 {path} is not a run directory (no config.json)")
        config = read_json(path / "config.json")
        got = (config.get("task"), (config.get("task_kwargs") or {}).get("level", "easy"))
        if got != (env, level):
            raise ValueError(
                f"--stage1 {path} is a run of {got[0]} level {got[1]}, this experiment is {env} level {level}"
            )
        method = str(config.get("method"))
        if not method.startswith("morse"):
            raise ValueError(f"--stage1 {path} is a {method!r} run, not a MORSE one")
        if not (path / "summary.json").is_file():
            raise ValueError(f"--stage1 {path} is unfinished (no summary.json): stage 1 must have finished")
        seed = int(config["seed"])
        if seed in out:
            raise ValueError(f"--stage1 {out[seed]['run_dir']} and {path} are both runs of seed {seed}")
        if provenance.is_dirty(config.get("commit")) and not allow_mixed:
            raise ValueError(
                f"--stage1 {path} was made by uncommitted code (commit {config['commit']}); pass "
                "--allow-mixed to use it anyway"
            )
        exported, file = export_run(path, export_dir / f"{env}_{level}_s{seed}_{which}.json", which)
        out[seed] = {
            "run_dir": str(path.resolve()),
            "method": method,
            "seed": seed,
            "which": exported.which,
            "commit": exported.source.get("commit"),
            "code_hash": exported.source.get("code_hash"),
            "success_rate": exported.source.get("success_rate"),
            "env_steps": exported.source.get("env_steps"),
            "state_dependent": exported.state_dependent,
            "weights_file": str(file.resolve()),
            "weights": dict(exported.items()),
        }
    return out


def weights_fingerprint(data: Mapping[str, Any]) -> str:
    """12 hex of the weights' identity: names, constant values and the ``delta_psi`` network, if any."""
    ident = {k: data.get(k) for k in ("names", "weights", "network")}
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:12]


# ------------------------------------------------------------------------------------------- the command
def _settings_mismatch(row: dict[str, Any], settings: dict[str, Any]) -> str | None:
    old = row.get("settings") or {}
    for key in SETTINGS:
        if json.dumps(old.get(key), sort_keys=True) != json.dumps(settings[key], sort_keys=True):
            return f"{key} {old.get(key)!r} (this command: {settings[key]!r})"
    return None


def _seeds(args: argparse.Namespace, stage1: dict[int, dict[str, Any]]) -> list[int]:
    seeds = sorted(stage1) if args.seeds is None else list(dict.fromkeys(args.seeds))
    if not seeds:
        raise ValueError("no seeds: give --stage1 DIR ... (MORSE run directories) or --seeds")
    if any(s < 0 for s in seeds):
        raise ValueError(f"--seeds must be >= 0, got {seeds}")
    if "MORSE" in args.sources:
        missing = [s for s in seeds if s not in stage1]
        if missing:
            raise ValueError(
                f"no stage-1 run of seed(s) {missing} among --stage1 (their seeds: {sorted(stage1)}); "
                "MORSE's stage 2 of seed s uses the stage-1 run of seed s"
            )
    return seeds


def plan(args: argparse.Namespace) -> tuple[Path, list[dict[str, Any]], dict[str, Any]]:
    """Check the inputs, export the stage-1 weights and list the runs to do.

    Returns:
        The results file, the jobs (:func:`morse.benchmarks.dr_stage2.run_stage2`'s argument) of the runs
        not finished in it, and its contents.

    Raises:
        ValueError, FileNotFoundError: Bad inputs (each naming the flag or path), or a finished row of other
            settings in the results file (naming the field).
    """
    from morse.benchmarks.parity_layout import parse_sets, task_layout, task_weights
    from morse.envs.domain_randomization import with_domain_randomization
    from morse.tasks.registry import make_task

    path = Path(args.out) / "results.json"
    task = make_task(args.env, level=args.level)
    ranges = {"mass": list(args.mass), "friction": list(args.friction), "damping": list(args.damping)}
    with_domain_randomization(task, 0, **ranges)  # bad ranges fail here, before anything runs
    layout = task_layout(task, parse_sets(args.set))
    steps = int(task.defaults["total_steps"]) if args.steps is None else int(args.steps)
    if min(steps, args.eval_episodes, args.checkpoint_every) < 1 or args.eval_episodes > EVAL_SEED_STRIDE:
        raise ValueError(
            f"--steps and --checkpoint-every must be >= 1 and --eval-episodes in 1..{EVAL_SEED_STRIDE}, got "
            f"{steps}, {args.checkpoint_every} and {args.eval_episodes}"
        )
    if "MORSE" in args.sources and not args.stage1:
        raise ValueError("--stage1 DIR ...: the MORSE run directories of stage 1 are needed for MORSE")
    runs_dir = Path(args.runs_dir)
    stage1 = read_stage1(args.stage1, args.env, args.level, args.which, runs_dir / "stage1", args.allow_mixed)
    seeds = _seeds(args, stage1)
    existing = load_results(path)
    rows = {r["key"]: r for r in existing["runs"]}
    jobs: list[dict[str, Any]] = []
    for seed in seeds:
        for method in args.sources:
            key = f"{args.env}/{args.level}/{method}/s{seed}"
            s1 = stage1[seed] if method == "MORSE" else None
            settings = {
                "steps": steps,
                "layout": layout,
                "ranges": ranges,
                "eval_episodes": int(args.eval_episodes),
                "weights": task_weights(task)
                if s1 is None
                else weights_fingerprint(read_json(s1["weights_file"])),
            }
            row = rows.get(key)
            if row is not None and "error" not in row:
                diff = _settings_mismatch(row, settings)
                if diff is not None:
                    raise ValueError(
                        f"{path} holds a finished row {key} with {diff}; use another --out (or the same "
                        "settings) to keep the rows comparable"
                    )
                continue
            jobs.append(
                {
                    "key": key,
                    "env": args.env,
                    "level": args.level,
                    "method": method,
                    "seed": seed,
                    "checkpoint_every": int(args.checkpoint_every),
                    "stage1": s1,
                    "settings": settings,
                    "run_dir": str(runs_dir / f"dr_{key.replace('/', '_')}"),
                    "command": command_line(args),
                }
            )
    return path, jobs, existing


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    command = command_line(args)
    if args.report_only:
        if not (out / "results.json").is_file():
            raise FileNotFoundError(f"--report-only: no results file {out / 'results.json'}")
        write_report(load_results(out / "results.json"), out, args.allow_mixed)
        print((out / "table.md").read_text())
        return 0
    backend = backend_from_args(args)
    path, jobs, existing = plan(args)
    todo = {j["key"] for j in jobs}
    kept = [r for r in existing["runs"] if "error" not in r and r["key"] not in todo]
    if jobs:
        check_append(path, kept, args.allow_mixed, refuse_dirty=True, file_versions=existing.get("versions"))
    done = len({r["key"] for r in existing["runs"] if "error" not in r})
    print(f"{len(jobs)} runs to go ({done} finished in the file) -> {path}")

    here = provenance.current()
    versions = provenance.package_versions()
    top_versions = existing.get("versions") if (kept and existing.get("versions")) else versions

    def build(runs: list[dict[str, Any]]) -> dict[str, Any]:
        runs = sorted(runs, key=lambda r: (r["env"], r["level"], r["method"], r["seed"]))
        return {
            "command": command,
            **here,
            "versions": top_versions,
            "runs": runs,
            "summary": summary_rows([r for r in runs if "error" not in r]),
        }

    data = merge_row(path, None, build)
    finished = backend.imap(
        run_stage2, jobs, args.workers, on_death="yield", expect=driver_expect(args.allow_mixed)
    )
    for i, (j, row) in enumerate(finished, 1):
        if isinstance(row, WorkerDied):  # killed, segfault: recorded like a crash, the other runs go on
            row = _error_row(jobs[j], f"WorkerDied: {row}", "")
        data = merge_row(path, row, build)
        status = row.get("error") or (
            f"success {row['success_dr']:.2f} under DR, {row['success_nominal']:.2f} nominal "
            f"({row['wall_s']:.0f} s)"
        )
        print(f"[{i}/{len(jobs)}] {row['key']}: {status}", flush=True)
    write_report(data, out, args.allow_mixed)
    print((out / "table.md").read_text())
    return 0
