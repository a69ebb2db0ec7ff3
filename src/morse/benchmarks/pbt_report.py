"""The results of PBT sweeps (:mod:`morse.benchmarks.pbt`) and their report. Each member trains
``--member-steps`` env steps (rounded up to epochs), a sweep ``population x member-steps``. The env steps to
the target are counted on the population's clock: when the members stand at member step ``x`` the population
has spent ``sum_m min(x, steps_m)``; the sweep's ``steps_to_target`` is that count at the first epoch whose
training success (the epoch's ended episodes, as in the TPE sweep and the MORSE runs) reached ``--target``
in any member. At the end every member evaluates its deterministic policy on ``eval_episodes`` fresh
episodes; the sweep's pick is the member with the best final ``P`` (what PBT ranks by), and its success is
the sweep's ``best_success``.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from morse.benchmarks.pbt_member import member_seed
from morse.benchmarks.pbt_scheduler import FACTORS, QUANTILE, RESAMPLE
from morse.benchmarks.speed import first_crossing
from morse.benchmarks.sweep_report import command_lines, paired_sections
from morse.utils.io import atomic_write_text
from morse.utils.stats import summarize

LABEL = "PBT (Ray Tune, constant weights)"


def population_curve(curves: Sequence[Sequence[Sequence[Any]]]) -> list[list[Any]]:
    """The population's curve on its clock: per member step ``x`` (the members' epochs, in order), the env
    steps the population has spent, ``sum_m min(x, steps_m)``, and the best training success of an epoch
    ending at ``x`` (None where none had ended episodes).

    Args:
        curves: Per member, its curve rows ``[env_steps, success, ...]`` in order.
    """
    budgets = [int(c[-1][0]) if c else 0 for c in curves]
    best: dict[int, float | None] = {}
    for curve in curves:
        for row in curve:
            x = int(row[0])
            s = best.get(x)
            best[x] = row[1] if s is None else (s if row[1] is None else max(s, row[1]))
    return [[sum(min(x, b) for b in budgets), best[x]] for x in sorted(best)]


def sweep_row(args: dict[str, Any], seed: int, reports: dict[int, list[dict[str, Any]]]) -> dict[str, Any]:
    """The sweep's results row from its members' reports (:func:`read_reports`)."""
    members = []
    for m in range(args["population"]):
        reps = reports[m]
        final = reps[-1]
        members.append(
            {
                "member": m,
                "seed": member_seed(seed, m),
                "initial_weights": reps[0]["weights"],  # a member is first exploited after its first report
                "final_weights": final["weights"],
                "final_score": final["score"],
                "eval_success": final.get("eval_success"),
                "env_steps": final["env_steps"],
                "curve": [row for r in reps for row in r["epochs"]],
                "exploits": [
                    {
                        "env_steps": r["start"]["env_steps"],
                        "donor": r["donor"],
                        "weights": r["weights"],
                        "state": r["start"]["state"],
                    }
                    for r in reps
                    if r["donor"] is not None
                ],
                "intervals": [
                    {k: r[k] for k in ("env_steps", "score", "weights", "donor", "start", "end_state")}
                    for r in reps
                ],
            }
        )
    curve = population_curve([m["curve"] for m in members])
    best = max(range(len(members)), key=lambda i: (members[i]["final_score"], -i))
    total = int(sum(m["env_steps"] for m in members))
    success = members[best]["eval_success"]
    return {
        "key": f"{args['env']}/{args['level']}/s{seed}",
        "env": args["env"],
        "level": args["level"],
        "seed": seed,
        "method": LABEL,
        "overrides": args["overrides"],
        "population": args["population"],
        "interval_env_steps": args["interval_epochs"] * args["steps_per_epoch"],
        # Ray's version shapes the decisions (its PBT), and is not among the file's ``versions``.
        "pbt": {
            "ray": importlib.metadata.version("ray"),
            "quantile_fraction": QUANTILE,
            "resample_probability": RESAMPLE,
            "factors": list(FACTORS),
        },
        "members": members,
        "exploits": sum(len(m["exploits"]) for m in members),
        "env_steps": total,
        "cumulative_env_steps": total,
        "curve": curve,
        "steps_to_target": first_crossing([curve], args["target"]),
        "best_member": best,
        "best_weights": members[best]["final_weights"],
        "best_success": float("nan") if success is None else float(success),
        "success_rate": float("nan") if success is None else float(success),
    }


def _results(runs: list[dict[str, Any]], args: dict[str, Any]) -> dict[str, Any]:
    """Top-level file: per-sweep rows plus, per env and level, the best members' success and the sweeps that
    reached the target."""
    runs = sorted(runs, key=lambda r: (r["env"], r["level"], r["seed"]))
    summary = []
    for env, level in sorted({(r["env"], r["level"]) for r in runs}):
        group = [r for r in runs if (r["env"], r["level"]) == (env, level)]
        summary.append(
            {
                "env": env,
                "level": level,
                "method": LABEL,
                "population": sorted({r["population"] for r in group}),
                "env_steps": int(np.mean([r["env_steps"] for r in group])),
                "reached": sum(r["steps_to_target"] is not None for r in group),
                **summarize([r["best_success"] for r in group]),
            }
        )
    return {
        "command": args["command"],
        **args.get("provenance", {}),
        "target": args["target"],
        "runs": runs,
        "summary": summary,
    }


def write_report(data: dict[str, Any], out: Path, others: list[dict[str, Any]] | None = None) -> None:
    """``table.md``: the best members' success (mean, CI, n), env steps to the target per sweep, and the
    sweeps beside the runs of ``others`` (MORSE, TPE sweeps, ... on the same env and level): env steps to the
    target and final success, paired by seed with MORSE at the PBT sweeps' budget."""
    runs = data["runs"]
    lines = [
        "# Ray Tune PBT over constant weights (a population of PPO runs per sweep)",
        "",
        *command_lines(runs),
        "",
        "| env | level | population | env steps | best member's success (mean) | 95 % CI | n |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in data["summary"]:
        lines.append(
            f"| {s['env']} | {s['level']} | {', '.join(map(str, s['population']))} | {s['env_steps']:,} | "
            f"{s['mean']:.3f} | [{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}] | {s['n']} |"
        )
    lines += [
        "",
        f"Env steps (all members together) until a member's training success first reached "
        f"{data['target']:.0%}, and the sweep's exploits:",
        "",
    ]
    for r in runs:
        hit = r["steps_to_target"]
        lines.append(
            f"- {r['env']} {r['level']} seed {r['seed']}: "
            + (f"{hit:,}" if hit is not None else f"not within {r['env_steps']:,}")
            + f"; {r['exploits']} exploits, best member {r['best_member']}"
        )
    lines += paired_sections(runs, others or [], data["target"])
    atomic_write_text(out / "table.md", "\n".join(lines) + "\n")
