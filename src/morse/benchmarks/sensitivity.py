"""``morse experiment sensitivity``: MORSE's success as one outer-loop setting is scaled (the paper's appendix
figures on the outer learning rate and on ``T_explore``).

Each ``--factors`` entry ``f`` runs MORSE on ``--env`` / ``--level`` for every seed with the setting at ``f``
times its default (the task's, else :class:`~morse.trainer.config.TrainConfig`'s):

* ``outer_lr``: both learning rates of the weights, ``lr_coef`` (the constant part) and ``lr_net`` (the
  state-dependent network), scaled together;
* ``explore_every``: ``T_explore``, the epochs between exploration checks (rounded, at least 1).

The runs go through :func:`morse.benchmarks.experiment.run_experiment` (resumable, rows appended as they
finish, one code per file). The report pairs every factor with ``f = 1`` seed by seed (a seed fixes the
initial weights), and states over which factors the mean success stays within ``--tolerance`` (0.1: the
paper's claim of robustness) of the default's.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from morse.benchmarks.backends import add_backend_arguments, backend_from_args
from morse.benchmarks.experiment import RunSpec, run_experiment, summarize_by
from morse.benchmarks.markdown import captioned_table
from morse.benchmarks.paired import difference_cells, difference_stats
from morse.trainer.config import TrainConfig
from morse.utils import provenance
from morse.utils.io import atomic_write_json, atomic_write_text, command_line

#: The settings that can be scaled, and the TrainConfig fields each one scales.
PARAMS = {"outer_lr": ("lr_coef", "lr_net"), "explore_every": ("explore_every",)}
#: The ``param`` of the runs at factor 1 (the defaults), which every param's report pairs with.
DEFAULT = "default"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", default="hopper", help="a registered task")
    p.add_argument("--level", default="hard", help="the task's level ('' for a task without levels)")
    p.add_argument("--param", required=True, choices=list(PARAMS))
    p.add_argument("--factors", type=float, nargs="+", required=True, help="multiples of the default")
    p.add_argument("--method", default="morse", help="the trained method (default: morse)")
    p.add_argument("--seeds", type=int, default=3, help="run seeds 0 .. SEEDS-1")
    p.add_argument("--steps", type=int, default=2_000_000)
    p.add_argument("--tolerance", type=float, default=0.1, help="the success band around the default's")
    p.add_argument("--out", default="results/sensitivity")
    p.add_argument("--runs-dir", default="runs/experiments/sensitivity")
    p.add_argument("--workers", type=int, default=2)
    add_backend_arguments(p)


def _defaults(env: str, level: str) -> tuple[Any, dict[str, Any]]:
    from morse.tasks.registry import make_task

    task = make_task(env, **({"level": level} if level else {}))
    return task, TrainConfig.task_defaults(task.defaults)


def setting(param: str, factor: float, base: dict[str, Any]) -> dict[str, Any]:
    """The TrainConfig fields of ``param`` at ``factor`` times their defaults ``base`` (all fields).

    Raises:
        ValueError: Unknown ``param`` or a factor that is not positive (names it).
    """
    if param not in PARAMS:
        raise ValueError(f"--param {param!r}: valid settings are {', '.join(PARAMS)}")
    if not factor > 0:
        raise ValueError(f"--factors: {factor} is not positive")
    out: dict[str, Any] = {}
    for name in PARAMS[param]:
        value = base[name] * factor
        out[name] = max(1, round(value)) if isinstance(base[name], int) else float(value)
    return out


def specs(args: argparse.Namespace) -> list[RunSpec]:
    """One run per factor and seed (keys ``env/level/method/param=xF/sS``; ``.../default/sS`` at x1)."""
    task, task_kw = _defaults(args.env, args.level)
    base = {**TrainConfig().to_dict(), **task_kw}
    kwargs = {"level": args.level} if args.level else {}
    out = []
    for factor in dict.fromkeys(args.factors):
        overrides = {} if factor == 1 else setting(args.param, factor, base)
        values = setting(args.param, factor, base)
        for seed in range(args.seeds):
            cfg = TrainConfig(
                **{
                    **task_kw,
                    "task": args.env,
                    "task_kwargs": kwargs,
                    "method": args.method,
                    "seed": seed,
                    "total_steps": args.steps,
                    "learner": dict(task.defaults.get("ppo_config", {})),
                    "checkpoint_every": 5,
                    **overrides,
                }
            )
            # The default's runs are shared by every param's figure (one key, param "default").
            param = DEFAULT if factor == 1 else args.param
            meta = {
                "env": args.env,
                "level": args.level,
                "param": param,
                "factor": factor,
                "values": values,
                "overrides": overrides,
            }
            where = DEFAULT if factor == 1 else f"{args.param}=x{factor:g}"
            key = f"{args.env}/{args.level}/{args.method}/{where}/s{seed}"
            out.append(RunSpec(key, args.method, cfg, meta))
    return out


def paired_to_default(runs: list[dict[str, Any]], tolerance: float) -> dict[str, Any]:
    """Per factor: mean success, its difference to ``f = 1`` paired by seed, and the factors whose mean
    stays within ``tolerance`` of the default's.

    Raises:
        ValueError: No finished run at factor 1 (the reference).
    """
    by: dict[float, dict[int, float]] = {}
    for r in runs:
        if "error" not in r:
            by.setdefault(float(r["factor"]), {})[int(r["seed"])] = float(r["success_rate"])
    if 1.0 not in by:
        raise ValueError("sensitivity: no finished run at factor 1, the default every factor is paired with")
    ref = by[1.0]
    rows, within = [], []
    for factor in sorted(by):
        seeds = sorted(set(by[factor]) & set(ref))
        mean = float(np.mean(list(by[factor].values())))
        row: dict[str, Any] = {"factor": factor, "mean": mean, "n": len(by[factor]), "per_seed": by[factor]}
        if factor != 1.0 and seeds:
            d = np.array([by[factor][s] - ref[s] for s in seeds])
            row["vs_default"] = difference_stats(d, seeds)
        if abs(mean - float(np.mean(list(ref.values())))) <= tolerance:
            within.append(factor)
        rows.append(row)
    return {"factors": rows, "tolerance": tolerance, "within_tolerance": within}


def write_report(
    data: dict[str, Any], out: Path, command: str, env: str, level: str, param: str, tolerance: float
) -> None:
    """``table_<param>.md``, ``paired_<param>.json`` (with ``command``, commit, code hash) and
    ``sensitivity_<param>.png`` of ``env`` / ``level``'s runs."""
    from morse.plotting.sensitivity import plot_sensitivity

    runs = [r for r in data["runs"] if "error" not in r and r.get("param") in (param, DEFAULT)]
    runs = [r for r in runs if r["env"] == env and r["level"] == level]
    rows_from = provenance.check_rows(runs, str(out / "results.json"), False, hint="Re-run at one commit")
    paired = paired_to_default(runs, tolerance)
    atomic_write_json(out / f"paired_{param}.json", {"command": command, **provenance.current(), **paired})
    cells = []
    for row in paired["factors"]:
        vs = row.get("vs_default")
        seeds = " ".join(f"{row['per_seed'][s]:.2f}" for s in sorted(row["per_seed"]))
        cells.append(
            [f"x{row['factor']:g}", f"{row['mean']:.3f}", seeds, *(difference_cells(vs) if vs else ["-"] * 4)]
        )
    within = paired["within_tolerance"]
    band = f"x{min(within):g} to x{max(within):g}" if within else "none"
    lines = [
        f"# Sensitivity to `{param}`",
        "",
        provenance.describe(rows_from),
        "",
        f"Command: `{command}`",
        *captioned_table(
            f"MORSE's deterministic success per factor of the default `{param}`; the difference to the "
            "default (x1) is paired by seed (bootstrap 95 % CI, n, wins / ties / losses).",
            ["factor", "success (mean)", "per seed", "vs x1", "95 % CI", "n", "w / t / l"],
            cells,
        ),
        "",
        f"Factors whose mean success is within {tolerance} of the default's: {band} ({len(within)} of "
        f"{len(paired['factors'])}).",
    ]
    atomic_write_text(out / f"table_{param}.md", "\n".join(lines) + "\n")
    plot_sensitivity(paired["factors"], out / f"sensitivity_{param}.png", param)


def run(args: argparse.Namespace) -> int:
    out, command = Path(args.out), command_line(args)
    data = run_experiment(
        specs(args),
        out / "results.json",
        args.runs_dir,
        command,
        args.workers,
        summarize_fn=summarize_by(["env", "level", "param", "factor"]),
        refuse_dirty=True,
        backend=backend_from_args(args),
    )
    write_report(data, out, command, args.env, args.level, args.param, args.tolerance)
    print((out / f"table_{args.param}.md").read_text())
    return 0
