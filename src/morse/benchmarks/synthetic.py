"""``morse bench synthetic``: the outer loop alone on synthetic landscapes (paper Sec. 5.1, Tables 1-2).

3 landscape families x 10 functions (seeds 0..9) x 10 runs (seeds 0..9, i.e. different start points),
budget 100 evaluations of ``f``, in ``d = 2`` dimensions (the paper's) or any ``--dim``; each function is
normalised by its range estimated by many-start local search (:mod:`morse.benchmarks.normalise`), recorded
in ``results.json`` with the largest unclamped value any run evaluated. Three tables:

1. *Timing of exploration* (paper ``tab:preliminary-res``): No Exploration (``gradient``), Periodic
   Exploration (``periodic``), MORSE (``morse``, our default) and MORSE (paper) (``morse-paper``, Alg. 1
   exactly), all with the RND sampler.
2. *Sampler* (paper ``tab:preliminary-res-rnd``, App. A.3): ``morse`` with the samplers random, CEM, CMA,
   RND (the MORSE row of Table 1, same runs) and BO.
3. *What a user would pick instead*, at the same budget and without gradients: random search, pycma
   CMA-ES and Optuna TPE (:mod:`morse.benchmarks.baselines`).

The score of a run is ``f`` at the answer (``OptimizeResult.f_final``: the final iterate, or for ``morse``
and the baselines the remembered best point); best-so-far (``f_best``) is reported too. Each cell is the
mean, std, bootstrap 95 % CI and n over all runs of all functions of a family, and "Average" pools the
three families. Jobs (method, family, function) run in a process pool; each job depends only on its
seeds, so the numbers do not depend on ``--workers``.

Outputs in ``--out`` (default ``results/synthetic`` for d = 2, else ``results/synthetic_d<D>``):
``results.json``, ``table.md`` and, for d = 2, ``landscapes.png`` and ``paths_<family>.png``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import shlex
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from morse.benchmarks.baselines import BASELINES, run_baseline
from morse.benchmarks.landscapes import FAMILIES, make_landscape
from morse.benchmarks.normalise import NORMALISER_VERSION
from morse.outer.optimize import optimize
from morse.utils import provenance
from morse.utils.io import atomic_write_json, atomic_write_text
from morse.utils.stats import summarize

BUDGET = 100
DIM = 2
EXPLORE_EVERY = 10
FULL = {"functions": 10, "runs": 10}
QUICK = {"functions": 3, "runs": 3}
AVERAGE = "Average"
LANDSCAPES = (*FAMILIES, AVERAGE)


@dataclass(frozen=True)
class Row:
    """One row of a table.

    Attributes:
        table: 1 (timing of exploration), 2 (sampler) or 3 (other tools).
        label: Method name in the files, exactly as the issue spells it.
        run: Key of the runs it reports (``"method/sampler"`` or a baseline name); rows sharing a key share
            their runs (RND in Table 2 is MORSE in Table 1).
    """

    table: int
    label: str
    run: str


ROWS: tuple[Row, ...] = (
    Row(1, "No Exploration", "gradient/rnd"),
    Row(1, "Periodic Exploration", "periodic/rnd"),
    Row(1, "MORSE", "morse/rnd"),
    Row(1, "MORSE (paper)", "morse-paper/rnd"),
    Row(2, "random", "morse/random"),
    Row(2, "CEM", "morse/cem"),
    Row(2, "CMA", "morse/cma"),
    Row(2, "RND", "morse/rnd"),
    Row(2, "BO", "morse/bo"),
    Row(3, "random-search", "random-search"),
    Row(3, "pycma", "pycma"),
    Row(3, "optuna-tpe", "optuna-tpe"),
)
TABLE_TITLES = {
    1: "Table 1 - timing of exploration (paper tab:preliminary-res); all with the RND sampler",
    2: "Table 2 - sampler of the `morse` method (paper tab:preliminary-res-rnd, App. A.3)",
    3: "Table 3 - tools a user would pick instead, same budget, no gradients (answer = best evaluated)",
}
# Slow jobs first so that the pool stays busy to the end (the order does not change any number).
_COST = {"morse/cma": 0, "pycma": 1, "optuna-tpe": 2, "morse/bo": 3}


def run_keys() -> list[str]:
    """The distinct run keys, in table order."""
    return list(dict.fromkeys(r.run for r in ROWS))


def run_one(
    key: str, family: str, function_seed: int, run_seed: int, budget: int = BUDGET, dim: int = DIM
) -> Any:
    """One run of ``key`` on instance ``function_seed`` of ``family`` in ``dim``-D: an OptimizeResult."""
    f = make_landscape(family, function_seed, dim)
    if key in BASELINES:
        return run_baseline(key, f, dim, budget=budget, seed=run_seed)
    method, sampler = key.split("/")
    return optimize(
        f, dim, budget=budget, method=method, sampler=sampler, explore_every=EXPLORE_EVERY, seed=run_seed
    )


def _job(job: tuple[str, str, int, tuple[int, ...], bool, int, int]) -> dict[str, Any]:
    """All runs of one (method, family, function); keeps the first run's path when ``keep`` is set.

    ``unclipped`` is the largest normalised value before the guard clamp over every evaluated point: above
    1 only if a run found a point above the estimated maximum.
    """
    key, family, fseed, run_seeds, keep, budget, dim = job
    out: dict[str, Any] = {"final": [], "best": [], "unclipped": -np.inf}
    f = make_landscape(family, fseed, dim)
    for i, rs in enumerate(run_seeds):
        res = run_one(key, family, fseed, rs, budget, dim)
        out["final"].append(res.f_final)
        out["best"].append(res.f_best)
        with torch.no_grad():
            top = float(f.unclipped(torch.as_tensor(res.path)).max())
        out["unclipped"] = max(out["unclipped"], top)
        if keep and i == 0:
            out["path"] = {
                "path": res.path.tolist(),
                "values": res.values.tolist(),
                "resets": list(res.resets),
                "returns": list(res.returns),
                "probes": list(res.probes),
                "x_final": np.asarray(res.x_final).tolist(),
                "f_final": res.f_final,
                "scatter": key in BASELINES,
            }
    return out


def _init_worker() -> None:
    torch.set_num_threads(1)


def run_jobs(
    keys: Sequence[str],
    families: Sequence[str],
    function_seeds: Sequence[int],
    run_seeds: Sequence[int],
    workers: int = 2,
    budget: int = BUDGET,
    dim: int = DIM,
) -> dict[tuple[str, str, int], dict[str, Any]]:
    """Run every (key, family, function) job; results keyed by it (path kept for the first function).

    The landscapes' ranges are estimated (or read from the cache) here first, so workers only read them.
    """
    for fam in families:
        for s in function_seeds:
            make_landscape(fam, int(s), dim)
    jobs = [
        (k, fam, int(s), tuple(int(r) for r in run_seeds), s == function_seeds[0], budget, dim)
        for k in keys
        for fam in families
        for s in function_seeds
    ]
    jobs.sort(key=lambda j: _COST.get(j[0], 99))
    if workers <= 1:
        prev = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            outs = [_job(j) for j in jobs]
        finally:
            torch.set_num_threads(prev)
    else:
        with mp.get_context("spawn").Pool(workers, initializer=_init_worker) as pool:
            outs = pool.map(_job, jobs, chunksize=1)
    return {(j[0], j[1], j[2]): o for j, o in zip(jobs, outs, strict=True)}


def _cell(row: Row, landscape: str, final: list[float], best: list[float]) -> dict[str, Any]:
    s, b = summarize(final), summarize(best)
    return {
        "table": row.table,
        "method": row.label,
        "landscape": landscape,
        **s,
        "best_mean": b["mean"],
        "best_std": b["std"],
        "best_ci95": b["ci95"],
    }


def build_cells(
    results: dict[tuple[str, str, int], dict[str, Any]],
    families: Sequence[str],
    function_seeds: Sequence[int],
) -> list[dict[str, Any]]:
    """One cell per (row, landscape), landscapes in the order of :data:`LANDSCAPES`."""
    cells = []
    for row in ROWS:
        all_final: list[float] = []
        all_best: list[float] = []
        for fam in families:
            final = [v for s in function_seeds for v in results[(row.run, fam, s)]["final"]]
            best = [v for s in function_seeds for v in results[(row.run, fam, s)]["best"]]
            cells.append(_cell(row, fam, final, best))
            all_final += final
            all_best += best
        cells.append(_cell(row, AVERAGE, all_final, all_best))
    return cells


def format_table(cells: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    """Markdown tables laid out like the paper's: rows = methods, columns = landscapes."""
    by = {(c["method"], c["landscape"]): c for c in cells}
    landscapes = [ls for ls in LANDSCAPES if any(c["landscape"] == ls for c in cells)]
    n_per = meta["n_functions"] * meta["n_runs"]
    lines = [
        "# Synthetic landscapes: the outer loop alone (paper Sec. 5.1)",
        "",
        f"Command: `{meta['command']}`  ",
        f"Commit: `{meta['commit']}`; wall time {meta['wall_s']:.0f} s; budget {meta['budget']} evaluations "
        f"of f; d = {meta['dim']}.  ",
        f"{meta['n_functions']} functions x {meta['n_runs']} runs per family: n = {n_per} per family, "
        f"n = {n_per * len(meta['families'])} for Average.",
        "",
        "Cells: mean score (std) [bootstrap 95 % CI]. Score = f at the answer: the final iterate (for "
        "`MORSE` and the Table 3 tools, the best point remembered).",
        "",
        f"Normalisation: each function's raw min and max estimated by many-start projected Adam from the "
        f"best and worst of a dense point set (normaliser v{meta['normaliser']['version']}); largest "
        f"unclamped value evaluated by any run: {meta['normaliser']['max_unclipped']:.6f}.",
        "",
    ]

    def block(title: str, rows: list[str], key: str, extra: list[str] = ()) -> None:
        lines.extend(
            [f"## {title}", "", "| | " + " | ".join(landscapes) + " |", "|---" * (len(landscapes) + 1) + "|"]
        )
        for label in [*rows, *extra]:
            vals = []
            for ls in landscapes:
                c = by[(label, ls)]
                m, sd, ci = (
                    (c["mean"], c["std"], c["ci95"])
                    if key == "final"
                    else (c["best_mean"], c["best_std"], c["best_ci95"])
                )
                vals.append(f"{m:.3f} ({sd:.3f}) [{ci[0]:.3f}, {ci[1]:.3f}]")
            name = label if label in rows else f"*{label}* (Table 1)"
            lines.append(f"| {name} | " + " | ".join(vals) + " |")
        lines.append("")

    for t, title in TABLE_TITLES.items():
        rows = [r.label for r in ROWS if r.table == t]
        block(title, rows, "final", ["MORSE"] if t == 3 else [])
    block(
        "Best-so-far (f_best: best value evaluated during the run)",
        list(dict.fromkeys(r.label for r in ROWS)),
        "best",
    )
    return "\n".join(lines)


def make_figures(
    out: Path,
    results: dict[tuple[str, str, int], dict[str, Any]],
    families: Sequence[str],
    function_seed: int,
) -> list[str]:
    """``landscapes.png`` and one ``paths_<family>.png`` per family (first function, first run)."""
    from morse.plotting.synthetic import plot_landscapes, plot_paths

    files = [
        plot_landscapes([make_landscape(fam, function_seed, DIM) for fam in families], out / "landscapes.png")
    ]
    labels = {}
    for r in ROWS:
        labels.setdefault(r.run, r.label if r.run != "morse/rnd" else "MORSE (= RND)")
    for fam in families:
        runs = {labels[k]: results[(k, fam, function_seed)]["path"] for k in run_keys()}
        files.append(
            plot_paths(
                make_landscape(fam, function_seed, DIM),
                runs,
                out / f"paths_{fam}.png",
                title=f"{fam} (seed {function_seed}): optimisation paths of run 0",
            )
        )
    return [p.name for p in files]


def _command(args: argparse.Namespace) -> str:
    parts = ["morse", "bench", "synthetic"]
    if args.quick:
        parts.append("--quick")
    if args.dim != DIM:
        parts += ["--dim", str(args.dim)]
    parts += ["--out", str(_out_dir(args)), "--workers", str(args.workers)]
    for opt in ("functions", "runs", "function_offset"):
        if getattr(args, opt) is not None:
            parts += [f"--{opt.replace('_', '-')}", str(getattr(args, opt))]
    return shlex.join(parts)


def _out_dir(args: argparse.Namespace) -> Path:
    if args.out is not None:
        return Path(args.out)
    return Path("results/synthetic" if args.dim == DIM else f"results/synthetic_d{args.dim}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"{QUICK['functions']} functions x {QUICK['runs']} runs per family (< 60 s)",
    )
    parser.add_argument(
        "--dim", type=int, default=DIM, help=f"d, the number of weights (default: {DIM}, the paper's)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default: results/synthetic for d = 2, else results/synthetic_d<D>)",
    )
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default: 2)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    # Hidden knobs for tests and for tuning on other instances than the reported ones.
    parser.add_argument("--functions", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--runs", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--function-offset", type=int, default=None, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    size = dict(QUICK if args.quick else FULL)
    for k in ("functions", "runs"):
        if getattr(args, k) is not None:
            if getattr(args, k) < 1:
                raise ValueError(f"--{k} must be >= 1, got {getattr(args, k)}")
            size[k] = getattr(args, k)
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if args.dim < 1:
        raise ValueError(f"--dim must be >= 1, got {args.dim}")
    dim = int(args.dim)
    offset = args.function_offset or 0
    function_seeds = list(range(offset, offset + size["functions"]))
    run_seeds = list(range(size["runs"]))
    out = _out_dir(args)

    t0 = time.perf_counter()
    results = run_jobs(run_keys(), FAMILIES, function_seeds, run_seeds, workers=args.workers, dim=dim)
    wall = time.perf_counter() - t0
    cells = build_cells(results, FAMILIES, function_seeds)
    ranges = {fam: {str(s): make_landscape(fam, s, dim).range for s in function_seeds} for fam in FAMILIES}
    normaliser = {
        "version": NORMALISER_VERSION,
        "method": "many-start projected Adam from a dense point set (morse.benchmarks.normalise)",
        "max_unclipped": max(r["unclipped"] for r in results.values()),
        "ranges": {
            fam: {s: {"lo": r.lo, "hi": r.hi, "set_hi": r.set_hi} for s, r in by.items()}
            for fam, by in ranges.items()
        },
    }
    meta = {
        "command": _command(args),
        **provenance.current(),
        "versions": provenance.package_versions(),
        "budget": BUDGET,
        "wall_s": round(wall, 2),
        "n_functions": size["functions"],
        "n_runs": size["runs"],
        "dim": dim,
        "normaliser": normaliser,
        "explore_every": EXPLORE_EVERY,
        "families": list(FAMILIES),
        "function_seeds": function_seeds,
        "run_seeds": run_seeds,
        "score": "f_final (f at the answer); best_* = f_best (best evaluated)",
        "tables": {str(k): v for k, v in TABLE_TITLES.items()},
    }
    figures = [] if args.no_figures or dim != 2 else make_figures(out, results, FAMILIES, function_seeds[0])
    atomic_write_json(out / "results.json", {**meta, "figures": figures, "cells": cells})
    table = format_table(cells, meta)
    atomic_write_text(out / "table.md", table + "\n")
    print(table)
    figs = f" and {len(figures)} figures" if figures else ""
    print(f"wrote {out / 'results.json'}, {out / 'table.md'}{figs}")
    return 0
