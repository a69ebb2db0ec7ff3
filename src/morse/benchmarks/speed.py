"""Env steps to a success level: how soon each method gets there, read where final success saturates.

When every method of a cell ends at success 1.0 (HalfCheetah-hard at 8M), the final-success table cannot
tell them apart, but the curves can: a run that lands on good weights after two tries gets there millions
of steps before one that needs six. :func:`speed_stats` takes, per run, the cumulative env steps of the
first epoch whose *training* success reached ``target`` (:func:`first_crossing`), counts a run that never
got there at its budget (a censored value: the true figure is at least that), and reports per (env, level,
method) the mean with a bootstrap 95 % CI and, seed by seed, the difference from a reference method.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from morse.benchmarks.markdown import captioned_table
from morse.benchmarks.paired import difference_cells, difference_stats, seed_cells
from morse.utils.stats import bootstrap_ci


def first_crossing(curves: list[list[list[Any]]], target: float) -> int | None:
    """Cumulative env steps at which the first trial's per-epoch training success reached ``target``.

    Args:
        curves: Per trial, in order, the experiment curve rows ``[env_steps, success, ...]``.
        target: Success-rate threshold in ``[0, 1]``.
    """
    offset = 0
    for curve in curves:
        for row in curve:
            if row[1] is not None and row[1] >= target:
                return offset + int(row[0])
        offset += int(curve[-1][0]) if curve else 0
    return None


def speed_stats(
    runs: Sequence[dict[str, Any]], target: float = 0.8, reference: str = "MORSE"
) -> list[dict[str, Any]]:
    """Env steps to ``target`` training success per (env, level, method), and paired against ``reference``.

    Args:
        runs: Result rows with ``env``, ``level``, ``method``, ``seed``, ``curve`` and ``env_steps`` (the
            run's budget; default: the curve's last row). Rows without a curve or with an ``error``: skipped.
        target: Success rate whose first crossing counts, in ``(0, 1]``.
        reference: Method every other one is paired with, seed by seed.

    Returns:
        One row per (env, level, method): ``seeds``, ``steps`` (per seed, ``None`` = never reached),
        ``reached``, ``n``, ``mean`` and ``ci95`` of the steps with unreached runs counted at their budget,
        and, for methods other than the reference sharing seeds with it, ``paired``: a
        :func:`~morse.benchmarks.paired.difference_stats` row of method - reference steps (wins = the
        reference got there first).

    Raises:
        ValueError: ``target`` outside ``(0, 1]``, or two rows for the same (env, level, method, seed).
    """
    if not 0.0 < target <= 1.0:
        raise ValueError(f"target must be in (0, 1], got {target}")

    def hit_and_budget(r: dict[str, Any]) -> tuple[int | None, int] | None:
        if not r.get("curve"):
            return None
        return first_crossing([r["curve"]], target), int(r.get("env_steps", r["curve"][-1][0]))

    by = seed_cells(runs, hit_and_budget)

    def censored(cell: dict[int, tuple[int | None, int]], seeds: list[int]) -> np.ndarray:
        return np.array([float(cell[s][1] if cell[s][0] is None else cell[s][0]) for s in seeds])

    rows = []
    for (env, level, method), cell in sorted(by.items()):
        seeds = sorted(cell)
        values = censored(cell, seeds)
        row: dict[str, Any] = {
            "env": env,
            "level": level,
            "method": method,
            "target": target,
            "seeds": seeds,
            "steps": [cell[s][0] for s in seeds],
            "reached": sum(cell[s][0] is not None for s in seeds),
            "n": len(seeds),
            "mean": float(values.mean()),
            "ci95": list(bootstrap_ci(values)),
        }
        ref = by.get((env, level, reference))
        shared = sorted(set(cell) & set(ref)) if ref is not None and method != reference else []
        if shared:
            row["paired"] = {"reference": reference} | difference_stats(
                censored(cell, shared) - censored(ref, shared), shared
            )
        rows.append(row)
    return rows


def speed_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Markdown lines for :func:`speed_stats` rows (empty when there are none); steps in millions."""
    if not rows:
        return []
    target, ref = rows[0]["target"], next((r["paired"]["reference"] for r in rows if "paired" in r), None)

    def m(x: float | None) -> str:
        return "-" if x is None else f"{x / 1e6:.2f}"

    def paired(r: dict[str, Any]) -> list[str]:
        if "paired" not in r:
            return ["", "", "", ""]
        p = r["paired"] | {"diff": r["paired"]["diff"] / 1e6, "ci95": [c / 1e6 for c in r["paired"]["ci95"]]}
        return difference_cells(p)

    caption = (
        f"Env steps (millions) until a run's training success first reached {target:.0%}; a run that never "
        "did counts at its budget, so a mean with unreached runs is a lower bound (bootstrap 95 % CI over "
        "seeds; per seed '-' = not reached)."
    )
    header = ["env", "level", "method", "reached", "mean (M)", "95 % CI", "per seed (M)"]
    if ref is not None:
        caption += (
            f" Paired: method - {ref} on the seeds both ran; wins / ties / losses of {ref} (first there)."
        )
        header += [f"method - {ref} (M)", "95 % CI", "n", "wins / ties / losses"]
    return captioned_table(
        caption,
        header,
        [
            [
                r["env"],
                r["level"],
                r["method"],
                f"{r['reached']}/{r['n']}",
                f"{r['mean'] / 1e6:.2f}",
                f"[{r['ci95'][0] / 1e6:.2f}, {r['ci95'][1] / 1e6:.2f}]",
                " ".join(m(s) for s in r["steps"]),
                *(paired(r) if ref is not None else []),
            ]
            for r in rows
        ],
    )
