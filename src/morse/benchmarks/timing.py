"""What the outer loop costs inside real runs: its share of each run's training time.

Every PPO iteration's metrics row carries ``epoch_s`` (the whole iteration) and ``outer_s`` (the part spent
in the outer loop: hypergradient steps, the explorer's record and check, jumps and returns, see
:meth:`morse.trainer.trainer.Trainer.run_epoch`); an experiment row sums both over the run. The overhead of
a run over constant weights is then ``outer_s / (epoch_s - outer_s)``: measured within one process on the
run's own schedule, so the load of other processes (which drifts between separately timed runs by 20 % on
this machine) scales numerator and denominator alike. It leaves out what the outer loop changes inside the
inner update (none of our methods does: the PPO update is the same code under constant weights) and the
evaluation at the end.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from morse.benchmarks.markdown import captioned_table
from morse.utils.stats import summarize


def overhead_stats(runs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Outer-loop overhead per (env, level, method) over the runs that recorded their timing.

    Args:
        runs: Result rows with ``env``, ``level``, ``method``, ``epoch_s`` and ``outer_s`` (seconds; rows
            without them, or with an ``error``, are skipped).

    Returns:
        One row per group with at least one timed run and some outer-loop time: ``overhead`` =
        ``{mean, std, ci95, n}`` over runs of ``outer_s / (epoch_s - outer_s)``, ``per_run`` (same order as
        ``seeds``), ``seeds`` and the group's total ``epoch_s`` and ``outer_s``.

    Raises:
        ValueError: A row whose ``outer_s`` is negative or not below its ``epoch_s`` (names the row).
    """
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in runs:
        if "error" in r or r.get("epoch_s") is None or r.get("outer_s") is None:
            continue
        if not 0.0 <= r["outer_s"] < r["epoch_s"]:
            raise ValueError(
                f"run {r.get('key', r.get('method'))!r}: outer_s {r['outer_s']} must lie in "
                f"[0, epoch_s = {r['epoch_s']})"
            )
        groups.setdefault((r["env"], r["level"], r["method"]), []).append(r)
    rows = []
    for (env, level, method), group in sorted(groups.items()):
        group = sorted(group, key=lambda r: r["seed"])
        if not any(r["outer_s"] > 0 for r in group):
            continue  # no outer loop (Oracle): nothing to report
        shares = [r["outer_s"] / (r["epoch_s"] - r["outer_s"]) for r in group]
        rows.append(
            {
                "env": env,
                "level": level,
                "method": method,
                "overhead": summarize(shares),
                "per_run": shares,
                "seeds": [r["seed"] for r in group],
                "epoch_s": float(np.sum([r["epoch_s"] for r in group])),
                "outer_s": float(np.sum([r["outer_s"] for r in group])),
            }
        )
    return rows


def overhead_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Markdown lines for :func:`overhead_stats` rows (empty when there are none)."""
    return captioned_table(
        "Outer-loop overhead inside the runs: outer_s / (epoch_s - outer_s) per run (hypergradient, "
        "explorer, jumps; see morse.benchmarks.timing).",
        ["env", "level", "method", "overhead (mean)", "95 % CI", "n", "outer s / training s (all runs)"],
        [
            [
                r["env"],
                r["level"],
                r["method"],
                f"{100 * r['overhead']['mean']:.1f} %",
                f"[{100 * r['overhead']['ci95'][0]:.1f}, {100 * r['overhead']['ci95'][1]:.1f}] %",
                str(r["overhead"]["n"]),
                f"{r['outer_s']:.0f} / {r['epoch_s']:.0f}",
            ]
            for r in rows
        ],
    )
