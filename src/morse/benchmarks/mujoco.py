"""``morse experiment mujoco``: Oracle, Gradient, MORSE and the ablations on the MuJoCo tasks (Sec. 5.2).

Runs go two at a time through :mod:`morse.benchmarks.experiment` (checkpointed, resumable, finished runs
skipped) and are appended to ``results/mujoco/results.json`` with every env and level in one file.
``--calibrate`` instead trains the Oracle and checks the success thresholds (App. A.2 protocol).

The report refuses rows of mixed or unrecorded provenance (:func:`morse.utils.provenance.check_rows`:
``-dirty`` commits, several code hashes, several commits among rows without one) unless ``--allow-mixed``,
and then says so at the top of ``table.md``. Since the report would refuse them, a run of uncommitted code
or into a results file of other code is refused before anything trains (same flag).
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path
from typing import Any

from morse.benchmarks.backends import Backend, add_backend_arguments, backend_from_args
from morse.benchmarks.experiment import RunSpec, add_set_argument, load_results, run_experiment, summarize_by
from morse.benchmarks.landing import landing_stats, landing_table
from morse.benchmarks.paired import paired_stats, paired_table
from morse.benchmarks.speed import speed_stats, speed_table
from morse.benchmarks.timing import overhead_stats, overhead_table
from morse.trainer.config import TrainConfig
from morse.utils import provenance
from morse.utils.io import atomic_write_json, atomic_write_text, command_line

LABELS = {
    "Oracle": "oracle",
    "Constant": "constant",  # the run's random initial weights (per seed, as Gradient's), never updated
    "Gradient": "gradient",
    "MORSE": "morse",
    "MORSE (paper)": "morse-paper",
    "wo/ Gradient": "morse-no-gradient",
    "wo/ Performance Metric": "morse-no-performance",
    "wo/ Novelty Metric": "morse-no-novelty",
    "wo/ Reset Policy": "morse-no-policy-reset",
    "MORSE (no wait)": "morse-no-wait",  # ours minus the inner-convergence gate (not in the paper)
    "MORSE (BO sampler)": "morse-bo",  # jumps chosen by GP expected improvement (App. A.3's BO sampler)
}
ENVS = ("halfcheetah", "hopper", "walker2d")
#: The paper's Isaac Sim tasks as shipped here (vectorised, ``Task.make_vec_env``, with calibratable criteria:
#: :mod:`morse.benchmarks.vec_calibration`).
ISAAC_ENVS = ("quadcopter", "go1-2obj", "go1-9obj", "go1-13obj", "reach", "lift")


def add_arguments(
    p: argparse.ArgumentParser,
    envs: tuple[str, ...] = ENVS,
    out: str = "results/mujoco",
    default_env: str = "hopper",
    default_level: str = "hard",
) -> None:
    p.add_argument("--env", nargs="+", default=[default_env], choices=envs)
    p.add_argument("--level", nargs="+", default=[default_level], choices=["easy", "hard"])
    p.add_argument("--methods", nargs="+", default=["Oracle", "Gradient", "MORSE"], choices=list(LABELS))
    p.add_argument("--seeds", type=int, default=3, help="run seeds 0 .. SEEDS-1")
    p.add_argument(
        "--seed-list",
        type=int,
        nargs="+",
        default=None,
        metavar="SEED",
        help="run exactly these seeds instead (e.g. the seeds of a comparison where a setting can matter)",
    )
    p.add_argument(
        "--steps", type=int, default=1_000_000, help="env steps per run, identical for every method"
    )
    p.add_argument("--out", default=out)
    p.add_argument("--runs-dir", default=f"runs/experiments/{Path(out).name}")
    p.add_argument("--workers", type=int, default=2, help="runs at a time on the local backend")
    add_set_argument(p, "explore_every=10")
    p.add_argument(
        "--calibrate",
        action="store_true",
        help="train the Oracle per env and check/recalibrate the success thresholds (App. A.2)",
    )
    p.add_argument("--calibration-steps", type=int, default=3_000_000)
    p.add_argument(
        "--calibration-every", type=int, default=250_000, help="env steps between the Oracle's evaluations"
    )
    p.add_argument(
        "--calibration-seeds",
        type=int,
        nargs="+",
        default=[100, 101, 102],
        help="with --calibrate: the Oracle's training seeds (held out from the reported 0-7); the criteria "
        "come from their final policies pooled",
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="run nothing: rewrite table.md, landing.json and the figures from OUT/results.json",
    )
    p.add_argument(
        "--allow-mixed",
        action="store_true",
        help="accept rows of several code hashes / commits or of uncommitted (-dirty) code in one results "
        "file and its report (which then says it is mixed: not a headline table)",
    )
    add_backend_arguments(p)


def add_isaac_arguments(p: argparse.ArgumentParser) -> None:
    """``morse experiment isaac``: the same comparison on the Isaac-half tasks (vectorised), by default in
    the paper's Isaac weight box [0, 1] (Sec. 5.2: Isaac Sim weights are initialised and kept there)."""
    add_arguments(p, ISAAC_ENVS, "results/isaac_headline", default_env="quadcopter", default_level="easy")
    p.add_argument(
        "--calibration-episodes",
        type=int,
        default=400,
        help="with --calibrate: deterministic episodes of each seed's final policy (half as many for each "
        "earlier kept policy)",
    )


def run_isaac(args: argparse.Namespace) -> int:
    if args.calibrate:
        _local_only(backend_from_args(args))
        from morse.benchmarks.vec_calibration import calibrate

        return calibrate(args)
    return run(args)


def _local_only(backend: Backend) -> None:
    if backend.name != "local":
        raise ValueError("--calibrate runs on the local backend only: leave out --backend ray")


def run(args: argparse.Namespace) -> int:
    backend = backend_from_args(args)
    if args.calibrate and args.env[0] not in ISAAC_ENVS:
        _local_only(backend)
        from morse.benchmarks.calibration import calibrate

        return calibrate(args)
    if args.report_only:
        report_only(args.out, command_line(args), args.allow_mixed)
        print((Path(args.out) / "table.md").read_text())
        return 0
    overrides = TrainConfig.parse_overrides(args.set)
    seeds = sorted(set(args.seed_list)) if args.seed_list is not None else list(range(args.seeds))
    if any(s < 0 for s in seeds):
        raise ValueError(f"--seed-list: seeds must be >= 0, got {seeds}")
    specs: dict[str, RunSpec] = {}
    aliases: dict[str, tuple[str, dict[str, Any]]] = {}
    for env in args.env:
        for level in args.level:
            for label in args.methods:
                for seed in seeds:
                    key = f"{env}/{level}/{label}/s{seed}"
                    if label == "Oracle" and level != "easy":
                        # The Oracle's weights are the table's, inside both boxes: the level changes
                        # nothing about its run, so the hard row is the easy run's (checked on Hopper:
                        # identical curves). Run it once, at easy.
                        source = f"{env}/easy/{label}/s{seed}"
                        aliases[key] = (source, {"level": level})
                        level_run = "easy"
                    else:
                        source, level_run = key, level
                    if source not in specs:
                        specs[source] = _spec(env, level_run, label, seed, args.steps, overrides)
    out = Path(args.out)
    command = command_line(args)
    data = run_experiment(
        specs.values(),
        out / "results.json",
        args.runs_dir,
        command,
        args.workers,
        summarize_fn=summarize_by(["env", "level", "method"]),
        aliases=aliases,
        allow_mixed=args.allow_mixed,
        refuse_dirty=True,
        backend=backend,
    )
    write_report(data, out, command, args.allow_mixed)
    print((out / "table.md").read_text())
    return 0


def _spec(env: str, level: str, label: str, seed: int, steps: int, overrides: dict[str, Any]) -> RunSpec:
    """One run: the task's defaults (PPO, tab:hyperparameter) at ``steps``, plus ``overrides``."""
    from morse.tasks.registry import make_task

    task = make_task(env, level=level)
    cfg = TrainConfig(
        **{
            **TrainConfig.task_defaults(task.defaults),
            "task": env,
            "task_kwargs": {"level": level},
            "method": LABELS[label],
            "seed": seed,
            "total_steps": steps,
            "learner": dict(task.defaults.get("ppo_config", {})),
            "checkpoint_every": 5,
            **overrides,
        }
    )
    meta = {"env": env, "level": level, "overrides": overrides}
    return RunSpec(f"{env}/{level}/{label}/s{seed}", label, cfg, meta)


def write_report(
    data: dict[str, Any], out: Path, command: str, allow_mixed: bool = False, source: str | None = None
) -> None:
    """``table.md`` (one row per env/level/method, with the commits and config overrides of its runs, then
    the paired, landing, env-steps-to-80 % and outer-loop overhead tables), ``paired.json``,
    ``landing.json`` and ``speed.json`` (each recording ``command``, the command that wrote the report,
    its commit and code hash, and the provenance of the rows) and the figures.

    Args:
        data: A results dict (``runs``, ``summary``, ``command``).
        out: The folder written.
        command: The command writing the report.
        allow_mixed: Report rows of mixed provenance (the table then says so) instead of refusing.
        source: Where the rows come from, for the error (default ``out/results.json``).

    Raises:
        ValueError: Rows of mixed or unrecorded provenance (:func:`morse.utils.provenance.check_rows`)
            without ``allow_mixed``: nothing is written.
    """
    runs = [r for r in data["runs"] if "error" not in r]
    rows_from = provenance.check_rows(
        runs,
        source or str(out / "results.json"),
        allow_mixed,
        hint="Re-run them at one clean commit, or pass --allow-mixed for a report marked mixed",
    )
    meta = {"command": command, **provenance.current(), "rows": rows_from}
    old = "(rows from before per-row commands: see this file's git history)"
    commands = sorted({r.get("command", old) for r in runs}) or [data["command"]]
    envs = sorted({r["env"] for r in data["summary"]}) or sorted({r["env"] for r in runs})
    lines = [
        f"# {', '.join(envs) or 'No runs'} (PPO inner loop)",
        "",
        provenance.describe(rows_from),
        "",
        "Commands (each row below lists the commits of its runs):",
        "",
        *(f"- `{c}`" for c in commands),
        "",
        "| env | level | method | success (mean) | 95 % CI | std | n | skipped outer steps | overrides "
        "| commits |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in data["summary"]:
        group = [
            x for x in runs if (x["env"], x["level"], x["method"]) == (r["env"], r["level"], r["method"])
        ]
        over = sorted({json.dumps(x.get("overrides") or {}, sort_keys=True) for x in group})
        over_s = "; ".join(o.strip("{}").replace('"', "") or "-" for o in over)
        commits = ", ".join(sorted({str(x.get("commit", "?"))[:7] for x in group}))
        lines.append(
            f"| {r['env']} | {r['level']} | {r['method']} | {r['mean']:.3f} | "
            f"[{r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}] | {r['std']:.3f} | {r['n']} | {skip_rates(group)} | "
            f"{over_s} | {commits} |"
        )
    paired = paired_stats(runs)
    lines += paired_table(paired)
    # The gradient's own contribution: Gradient minus Constant from the same initial weights (same seeds).
    grad_vs_const = [r for r in paired_stats(runs, reference="Gradient") if r["method"] == "Constant"]
    lines += paired_table(grad_vs_const)
    landing = landing_stats(runs)
    lines += landing_table(landing)
    speed = speed_stats(runs)
    lines += speed_table(speed)
    lines += overhead_table(overhead_stats(runs))
    atomic_write_text(out / "table.md", "\n".join(lines) + "\n")
    atomic_write_json(out / "landing.json", {**meta, "groups": landing})
    atomic_write_json(out / "speed.json", {**meta, "groups": speed})
    atomic_write_json(out / "paired.json", {**meta, "groups": paired, "gradient_vs_constant": grad_vs_const})
    try:
        _plot_curves(data, out)
        _plot_weights(data, out)
    except ImportError as exc:  # the tables and JSON are written; only the figures need the extra
        warnings.warn(f"{out}: figures not drawn - {exc}", stacklevel=2)


def skip_rates(runs: list[dict[str, Any]]) -> str:
    """``"3/250 (1.2 %), worst run 5.0 %"``: skipped / attempted outer steps of ``runs`` ("-": none)."""
    steps = sum(int(r.get("outer_steps") or 0) for r in runs)
    if not steps:
        return "-"
    skips = sum(int(r.get("neumann_skips") or 0) for r in runs)
    worst = max(int(r.get("neumann_skips") or 0) / max(1, int(r.get("outer_steps") or 0)) for r in runs)
    return f"{skips}/{steps} ({100 * skips / steps:.1f} %), worst run {100 * worst:.1f} %"


def _plot_curves(data: dict[str, Any], out: Path) -> None:
    from morse.plotting.curves import plot_success_curves

    for env, level in sorted({(r["env"], r["level"]) for r in data["runs"] if "curve" in r}):
        groups = [
            (label, [r for r in data["runs"] if (r["env"], r["level"], r["method"]) == (env, level, label)])
            for label in LABELS
        ]
        plot_success_curves(
            groups, out / f"success_{env}_{level}.png", f"{env} {level}: mean +- std over seeds"
        )


def _plot_weights(data: dict[str, Any], out: Path) -> None:
    from morse.plotting.mujoco import plot_success_landscape, plot_weight_pca
    from morse.tasks.registry import make_task

    for env, level in sorted({(r["env"], r["level"]) for r in data["runs"] if "curve" in r}):
        runs = [r for r in data["runs"] if (r["env"], r["level"]) == (env, level) and "curve" in r]
        task = make_task(env, level=level)  # a MuJoCo or an Isaac-half task
        oracle = task.weight_vector(task.oracle, "oracle")
        if any(r["method"] != "Oracle" for r in runs):
            plot_weight_pca(
                [r for r in runs if r["method"] != "Oracle"],
                out / f"weights_pca_{env}_{level}.png",
                f"{env} {level}: weights per outer step (red x: jump landings)",
            )
        plot_success_landscape(
            runs, out / f"landscape_{env}_{level}.png", f"{env} {level}: success over weights", oracle
        )


def report_only(out: str | Path, command: str, allow_mixed: bool = False) -> None:
    """Rewrite the report of ``out/results.json`` (which must exist) without running anything."""
    out = Path(out)
    if not (out / "results.json").is_file():
        raise FileNotFoundError(f"--report-only: no results file {out / 'results.json'}")
    write_report(load_results(out / "results.json"), out, command, allow_mixed)
