"""``morse experiment cartpole``: Constant, Gradient, Gradient w/ Reset, MORSE on cartpole-mo (paper Sec. 4).

Also a constant-weight grid search as the practitioner's reference: every point of a grid over the four
weights is trained once (seed 0); the best point is then retrained with every seed, and that retraining is
the "Grid search" row (the best raw grid value is optimistic: it is a max over noisy runs).

Like the MuJoCo report, the table refuses rows of mixed or unrecorded provenance
(:func:`morse.utils.provenance.check_rows`) unless ``--allow-mixed`` (then it says so), and a run of
uncommitted code or into a results file of other code is refused before anything trains.
"""

from __future__ import annotations

import argparse
import itertools
import json
import warnings
from pathlib import Path
from typing import Any

from morse.benchmarks.backends import add_backend_arguments, backend_from_args
from morse.benchmarks.experiment import RunSpec, add_set_argument, load_results, run_experiment
from morse.benchmarks.paired import paired_stats, paired_table
from morse.envs.cartpole_mo import cartpole_mo_task
from morse.trainer.config import TrainConfig
from morse.utils import provenance
from morse.utils.io import atomic_write_text, command_line
from morse.utils.stats import summarize

LABELS = {
    "Constant": "constant",
    "Gradient": "gradient",
    "Gradient w/ Reset": "gradient-reset",
    "MORSE": "morse",
    "MORSE (paper)": "morse-paper",
}
GRID_LABEL = "Grid search"
NAMES = ("task", "survival", "position", "interference")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--methods", nargs="*", default=[*LABELS, GRID_LABEL], choices=[*LABELS, GRID_LABEL])
    p.add_argument("--steps", type=int, default=200_000, help="training env steps per run (all methods)")
    p.add_argument("--grid", type=float, nargs="*", default=[0.0, 0.5, 1.0], help="grid values per weight")
    p.add_argument("--out", default="results/cartpole")
    p.add_argument("--runs-dir", default="runs/experiments/cartpole")
    p.add_argument("--workers", type=int, default=2, help="runs at a time on the local backend")
    add_set_argument(p, "hyper_estimator=unroll")
    p.add_argument(
        "--allow-mixed",
        action="store_true",
        help="accept rows of several code hashes / commits or of uncommitted (-dirty) code in one results "
        "file and its table (which then says it is mixed: not a headline table)",
    )
    add_backend_arguments(p)


def _config(
    method: str,
    seed: int,
    steps: int,
    init: dict[str, float] | None = None,
    overrides: dict[str, Any] | None = None,
) -> TrainConfig:
    """The task's own defaults (10 envs x 100 steps, grad_every 1, explore_every 25) at ``steps``, plus
    ``overrides`` (TrainConfig fields)."""
    base = {
        **TrainConfig.task_defaults(cartpole_mo_task().defaults),
        "total_steps": steps,
        "checkpoint_every": 25,
        **(overrides or {}),
    }
    return TrainConfig(task="cartpole-mo", method=method, seed=seed, init_weights=init, **base)


def _grid_key(point: tuple[float, ...]) -> str:
    return "grid/" + ",".join(f"{v:g}" for v in point)


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    results = out / "results.json"
    command = command_line(args)
    over = TrainConfig.parse_overrides(args.set)
    meta = {"overrides": over}
    specs = [
        RunSpec(f"{label}/s{s}", label, _config(LABELS[label], s, args.steps, None, over), meta)
        for label in LABELS
        if label in args.methods
        for s in range(args.seeds)
    ]
    grid_points = list(itertools.product(args.grid, repeat=len(NAMES))) if GRID_LABEL in args.methods else []
    specs += [
        RunSpec(
            _grid_key(pt),
            "grid-point",
            _config("constant", 0, args.steps, dict(zip(NAMES, pt, strict=True)), over),
            {"grid_weights": dict(zip(NAMES, pt, strict=True)), **meta},
        )
        for pt in grid_points
    ]
    extra = {"task": "cartpole-mo", "steps": args.steps, "seeds": args.seeds, "overrides": over}
    backend = backend_from_args(args)

    def run(run_specs: list[RunSpec], extra: dict[str, Any]) -> dict[str, Any]:
        return run_experiment(
            run_specs,
            results,
            args.runs_dir,
            command,
            args.workers,
            summarize_fn=_summary,
            extra=extra,
            allow_mixed=args.allow_mixed,
            refuse_dirty=True,
            backend=backend,
        )

    data = run(specs, extra)
    if grid_points:
        grid_runs = [r for r in data["runs"] if r["method"] == "grid-point"]
        best = max(grid_runs, key=lambda r: (r["success_rate"], r["key"]))
        best_w = best["grid_weights"]
        extra = {
            **extra,
            "grid": {
                "values": args.grid,
                "points": len(grid_points),
                "best_weights": best_w,
                "best_raw_success": best["success_rate"],
                "env_steps_total": len(grid_points) * args.steps,
            },
        }
        specs2 = [
            RunSpec(f"{GRID_LABEL}/s{s}", GRID_LABEL, _config("constant", s, args.steps, best_w, over), meta)
            for s in range(args.seeds)
        ]
        data = run(specs2, extra)
    write_report(data, out, args.allow_mixed)
    print((out / "table.md").read_text())
    return 0


def _summary(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    order = [*LABELS, GRID_LABEL]
    rows = []
    for label in order:
        vals = [r["success_rate"] for r in runs if r["method"] == label]
        if vals:
            rows.append({"method": label, **summarize(vals)})
    return rows


def _overrides_line(runs: list[dict[str, Any]]) -> list[str]:
    """The ``--set`` fields the finished runs trained with, read from their rows, as a line of the report
    (by method where the runs differ; no line when no run has any)."""
    by: dict[str, set[str]] = {}
    for r in runs:
        if "error" not in r:
            over = r.get("overrides") or {}
            text = ", ".join(f"`{k}={json.dumps(v)}`" for k, v in sorted(over.items())) or "none"
            by.setdefault(text, set()).add(r["method"])
    if set(by) <= {"none"}:
        return []
    if len(by) == 1:
        return ["", f"Settings on top of the task's defaults (`--set`): {next(iter(by))}."]
    parts = "; ".join(f"{', '.join(sorted(m))}: {t}" for t, m in sorted(by.items()))
    return ["", f"Settings on top of the task's defaults (`--set`), by run: {parts}."]


def _seed_rows(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The methods' rows (not the grid points), named by env and level for the paired comparison."""
    return [
        {**r, "env": "cartpole-mo", "level": "-"}
        for r in runs
        if "error" not in r and r["method"] in [*LABELS, GRID_LABEL]
    ]


def write_report(data: dict[str, Any], out: Path, allow_mixed: bool = False) -> None:
    """``table.md`` and ``success_curves.png`` from the results dict.

    Raises:
        ValueError: Rows of mixed or unrecorded provenance (:func:`morse.utils.provenance.check_rows`)
            without ``allow_mixed``: nothing is written.
    """
    rows_from = provenance.check_rows(
        [r for r in data["runs"] if "error" not in r],
        str(out / "results.json"),
        allow_mixed,
        hint="Re-run them at one clean commit, or pass --allow-mixed for a table marked mixed",
    )
    lines = [
        f"# Multi-objective CartPole ({data.get('steps')} env steps per run, REINFORCE inner loop)",
        "",
        f"Command: `{data['command']}` at commit `{data['commit']}`.",
        "",
        provenance.describe(rows_from),
        *_overrides_line(data["runs"]),
        "",
        "| Method | success rate (mean) | 95 % CI | std | n |",
        "|---|---|---|---|---|",
    ]
    for row in data["summary"]:
        lo, hi = row["ci95"]
        lines.append(
            f"| {row['method']} | {row['mean']:.3f} | [{lo:.3f}, {hi:.3f}] | {row['std']:.3f} | {row['n']} |"
        )
    if "grid" in data:
        g = data["grid"]
        lines += [
            "",
            f"Grid search: {g['points']} constant-weight point{'s' * (g['points'] != 1)} "
            f"({g['values']} per weight), one seed each, "
            f"{g['env_steps_total']:,} env steps in all; best point {g['best_weights']} "
            f"(raw success {g['best_raw_success']:.2f}, retrained with every seed in the row above).",
        ]
    rows = _seed_rows(data["runs"])
    lines += paired_table(paired_stats(rows))
    lines += paired_table([r for r in paired_stats(rows, reference="Gradient") if r["method"] == "Constant"])
    lines += [
        "",
        "Success rate = fraction of 100 fresh episodes of the deterministic policy (argmax action), one per "
        "env slot, that survive 100 steps and end right of x = 0.5; CI = bootstrap 95 % over seeds.",
    ]
    atomic_write_text(out / "table.md", "\n".join(lines) + "\n")
    try:
        _plot(data, out / "success_curves.png")
    except ImportError as exc:  # the tables and JSON are written; only the figures need the extra
        warnings.warn(f"{out}: figures not drawn - {exc}", stacklevel=2)


def _plot(data: dict[str, Any], path: Path) -> None:
    from morse.plotting.curves import plot_success_curves

    groups = [(label, [r for r in data["runs"] if r["method"] == label]) for label in [*LABELS, GRID_LABEL]]
    plot_success_curves(groups, path, "cartpole-mo: mean +- std over seeds")


def report_only(out: str | Path, allow_mixed: bool = False) -> None:
    """Rewrite table and figure from an existing results file."""
    out = Path(out)
    write_report(load_results(out / "results.json"), out, allow_mixed)
