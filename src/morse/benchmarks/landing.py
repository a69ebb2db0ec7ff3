"""How often a weight vector tried by the outer loop "lands": a measure of how hard a task's weight space is.

Each run's curve (``[env_steps, success_rate, P, weights, event]`` per PPO iteration, see
:func:`morse.benchmarks.experiment.curve_rows`) is cut into *windows*: the iterations trained under one
tried weight vector - the initial one, then one per ``jump`` (a ``return`` goes back to a point already
tried and is not a new window). The record that carries an event reports the iteration trained *before*
the move, so it belongs to the window that ends there. A window *lands* if the training success reached
``threshold`` in it; windows cut short by the end of the budget (fewer than ``min_len`` iterations) are not
judged.

With a landing rate ``p`` per tried vector, a run that tries ``k`` vectors misses them all with
probability ``(1 - p)^k`` (if tries were independent). A run that lands keeps its vector, so only the runs
that do not land use their whole budget of tries: :func:`landing_stats` reports the fraction of runs that
never landed next to ``(1 - p)^k`` for ``k`` = the most vectors any run of the group tried.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from morse.benchmarks.markdown import captioned_table
from morse.utils.stats import bootstrap_ci


def windows(curve: Sequence[Sequence[Any]]) -> list[dict[str, Any]]:
    """Cut one run's curve into the windows of the weight vectors it tried.

    Args:
        curve: Rows ``[env_steps, success_rate, P, weights, event]``.

    Returns:
        Per window ``{"start": i, "len": n, "max_success": s, "kind": "initial" | "jump" | "return"}``,
        where ``start`` is the index of the first iteration trained under the window's weights.
    """
    out: list[dict[str, Any]] = []
    start, kind = 0, "initial"
    for i, row in enumerate(curve):
        event = row[4]
        if event in ("jump", "return"):
            out.append(_window(curve, start, i + 1, kind))
            start, kind = i + 1, event
    if start < len(curve):
        out.append(_window(curve, start, len(curve), kind))
    return out


def _window(curve: Sequence[Sequence[Any]], lo: int, hi: int, kind: str) -> dict[str, Any]:
    succ = [float(r[1]) for r in curve[lo:hi] if r[1] is not None]
    return {"start": lo, "len": hi - lo, "max_success": max(succ, default=0.0), "kind": kind}


def landing_stats(
    runs: Sequence[dict[str, Any]], threshold: float = 0.5, min_len: int = 9
) -> list[dict[str, Any]]:
    """Landing rate per (env, level, method) over the runs that carry a curve and tried more than one vector.

    Args:
        runs: Result rows with ``env``, ``level``, ``method``, ``seed``, ``curve``.
        threshold: Training success a window must reach to count as landed.
        min_len: Shortest judged window, in iterations.

    Returns:
        One row per group: ``tried`` (judged windows), ``landed``, ``rate`` with its bootstrap ``ci95`` over
        windows, ``runs``, ``runs_never_landed`` (seeds), ``max_tries`` (the most judged windows of a run)
        and ``p_miss_all`` = ``(1 - rate) ** max_tries``.
    """
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in runs:
        if "curve" not in r or "error" in r:
            continue
        groups.setdefault((r["env"], r["level"], r["method"]), []).append(r)
    rows = []
    for (env, level, method), group in sorted(groups.items()):
        per_run = []
        for r in sorted(group, key=lambda r: r["seed"]):
            judged = [w for w in windows(r["curve"]) if w["kind"] != "return" and w["len"] >= min_len]
            per_run.append((r["seed"], [w["max_success"] >= threshold for w in judged]))
        if not any(len(hits) > 1 for _, hits in per_run):
            continue  # no exploration in this group: a landing rate would just restate the success
        hits_all = [h for _, hits in per_run for h in hits]
        if not hits_all:
            continue
        rate = float(np.mean(hits_all))
        rows.append(
            {
                "env": env,
                "level": level,
                "method": method,
                "threshold": threshold,
                "tried": len(hits_all),
                "landed": int(np.sum(hits_all)),
                "rate": rate,
                "ci95": list(bootstrap_ci(np.asarray(hits_all, dtype=float))),
                "runs": len(per_run),
                "runs_never_landed": [s for s, hits in per_run if not any(hits)],
                "max_tries": max(len(hits) for _, hits in per_run),
                "p_miss_all": float((1.0 - rate) ** max(len(hits) for _, hits in per_run)),
            }
        )
    return rows


def landing_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Markdown lines for :func:`landing_stats` rows (empty when there are none)."""
    thr = rows[0]["threshold"] if rows else ""
    return captioned_table(
        f"Landing: a tried weight vector (initial or jump target) lands if training success reached {thr} "
        "while it was held; (1 - rate)^k: chance that k tries (the most of any run) all miss.",
        [
            *("env", "level", "method", "landed / tried", "rate", "95 % CI", "runs", "never landed"),
            *("k", "(1 - rate)^k"),
        ],
        [
            [
                r["env"],
                r["level"],
                r["method"],
                f"{r['landed']} / {r['tried']}",
                f"{r['rate']:.2f}",
                f"[{r['ci95'][0]:.2f}, {r['ci95'][1]:.2f}]",
                str(r["runs"]),
                _never(r["runs_never_landed"]),
                str(r["max_tries"]),
                f"{r['p_miss_all']:.2f}",
            ]
            for r in rows
        ],
    )


def _never(seeds: list[int]) -> str:
    """``-``, ``1 (seed 3)`` or ``2 (seeds 1, 3)``: a count that cannot be read as a seed, and the seeds."""
    if not seeds:
        return "-"
    return f"{len(seeds)} (seed{'s' if len(seeds) > 1 else ''} {', '.join(str(s) for s in seeds)})"
