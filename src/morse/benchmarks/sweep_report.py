"""The report of ``morse experiment sweep`` (:mod:`morse.benchmarks.sweep`): best success after each trial,
env steps to the target, and the comparison with the experiment runs of other methods."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from morse.benchmarks.markdown import captioned_table
from morse.benchmarks.paired import paired_stats, paired_table
from morse.benchmarks.speed import first_crossing, speed_stats, speed_table
from morse.utils.io import atomic_write_text
from morse.utils.stats import summarize

LABEL = "Optuna TPE (constant weights)"


def write_report(data: dict[str, Any], out: Path, others: list[dict[str, Any]] | None = None) -> None:
    """``table.md``: best success so far after each trial (mean, CI, n) and env steps to the target, for the
    sweeps and for the experiment runs in ``others`` (MORSE, Gradient, ... on the same env and level)."""
    lines = [
        "# Optuna TPE over constant weights (each trial one PPO run)",
        "",
        *command_lines(data["runs"]),
        "",
        "| env | level | trials | env steps | best success so far (mean) | 95 % CI | n |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in data["summary"]:
        lines.append(
            f"| {s['env']} | {s['level']} | {s['trials']} | {s['env_steps']:,} | {s['mean']:.3f} | "
            f"[{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}] | {s['n']} |"
        )
    lines += ["", f"Env steps until a trial's training success first reached {data['target']:.0%}:", ""]
    for r in data["runs"]:
        hit = r["steps_to_target"]
        total = r["cumulative_env_steps"][-1]
        lines.append(
            f"- {r['env']} {r['level']} seed {r['seed']}: "
            + (f"{hit:,}" if hit is not None else f"not within {total:,}")
        )
    lines += _comparison(data, others or [])
    lines += paired_sections([as_run(r) for r in data["runs"]], others or [], data["target"])
    atomic_write_text(out / "table.md", "\n".join(lines) + "\n")


def command_lines(runs: list[dict[str, Any]]) -> list[str]:
    """One line per distinct (command, commit, code hash) of the sweep rows ``runs``."""
    return [
        f"- `{c}` (commit `{str(k)[:7]}`, code hash `{h}`)"
        for c, k, h in sorted({(r["command"], r["commit"], r.get("code_hash", "unknown")) for r in runs})
    ]


def budget_label(method: str, env_steps: float) -> str:
    """``"MORSE, 2.0M steps"``: a method's runs are compared at one env-step budget."""
    return f"{method}, {env_steps / 1e6:.1f}M steps"


def as_run(row: dict[str, Any]) -> dict[str, Any]:
    """A TPE sweep row as an experiment run row (``method``, ``seed``, ``curve`` on the sweep's cumulative
    env steps, ``env_steps`` = the sweep's total, ``success_rate`` = its best trial's), so that the paired
    reports (:func:`morse.benchmarks.speed.speed_stats`, :func:`morse.benchmarks.paired.paired_stats`)
    read it beside MORSE's runs."""
    offsets = [0, *row["cumulative_env_steps"][:-1]]
    curve = [
        [off + int(c[0]), c[1]] for off, t in zip(offsets, row["trials"], strict=True) for c in t["curve"]
    ]
    return {
        "key": row["key"],
        "env": row["env"],
        "level": row["level"],
        "seed": row["seed"],
        "method": LABEL,
        "env_steps": int(row["cumulative_env_steps"][-1]),
        "success_rate": row["best_success"],
        "curve": curve,
    }


def _comparison(data: dict[str, Any], others: list[dict[str, Any]]) -> list[str]:
    """Rows ``method | runs reaching the target | env steps of each run, by seed`` per env and level, for the
    runs of ``others`` at budgets other than the sweeps' (those at the sweeps' budget, and the sweeps
    themselves, are in :func:`paired_sections`' tables). With sweeps of several budgets nothing is paired,
    so every group is listed here, the sweeps included."""
    target = data["target"]
    paired_at = sweep_budget([as_run(r) for r in data["runs"]])
    rows: list[str] = []
    for env, level in sorted({(r["env"], r["level"]) for r in data["runs"]}):
        groups: dict[str, list[int | None]] = {}
        if paired_at is None:
            groups[LABEL] = [
                r["steps_to_target"] for r in data["runs"] if (r["env"], r["level"]) == (env, level)
            ]
        for r in sorted(
            others, key=lambda r: (str(r.get("method")), r.get("env_steps", 0), r.get("seed", 0))
        ):
            if (r.get("env"), r.get("level")) == (env, level) and "curve" in r:
                name = budget_label(r["method"], r.get("env_steps", r["curve"][-1][0]))
                if paired_at is None or not name.endswith(paired_at):
                    groups.setdefault(name, []).append(first_crossing([r["curve"]], target))
        for method, hits in groups.items():
            shown = ", ".join(f"{h:,}" if h is not None else "-" for h in hits)
            n_hit = sum(h is not None for h in hits)
            rows.append(f"| {env} | {level} | {method} | {n_hit}/{len(hits)} | {shown} |")
    if not rows:
        return []
    return [
        "",
        f"Env steps to {target:.0%} training success of the runs at other budgets than the sweeps' (not "
        "paired; a run that never got there counts as not reached):",
        "",
        "| env | level | method | reached | env steps (each run) |",
        "|---|---|---|---|---|",
        *rows,
    ]


def sweep_budget(runs: Sequence[dict[str, Any]]) -> str | None:
    """The label suffix (``", 2.0M steps"``) of the one env-step budget of the sweep runs ``runs``, at which
    they are paired; None when they have several."""
    budgets = {budget_label("", r["env_steps"]) for r in runs}
    return next(iter(budgets)) if len(budgets) == 1 else None


def comparable_runs(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows of experiment, TPE-sweep and PBT-sweep results files as run rows labelled ``"method, N.NM
    steps"`` (one method is compared with another at one budget), for the paired reports."""
    out = []
    for r in rows:
        if "error" in r:
            continue
        if "trials" in r and "cumulative_env_steps" in r:  # a TPE sweep
            r = as_run(r)
        if "curve" not in r or "method" not in r or "success_rate" not in r:
            continue
        out.append({**r, "method": budget_label(r["method"], r.get("env_steps", r["curve"][-1][0]))})
    return out


def paired_sections(
    runs: Sequence[dict[str, Any]], others: Sequence[dict[str, Any]], target: float
) -> list[str]:
    """Env steps to ``target`` and final success of every method at the budget of the sweeps ``runs`` (on
    their env and level; the runs of ``others`` at other budgets are left out), each paired by seed with
    MORSE at that budget (when ``others`` has such MORSE runs)."""
    at = sweep_budget(runs)  # ", 2.0M steps"
    if at is None:
        budgets = sorted({budget_label("MORSE", r["env_steps"]) for r in runs})
        return ["", f"Sweeps of several budgets ({', '.join(budgets)}): no comparison at equal env steps."]
    reference = f"MORSE{at}"
    cells = {(r["env"], r["level"]) for r in runs}
    all_runs = [
        r
        for r in comparable_runs([*runs, *others])
        if (r["env"], r["level"]) in cells and r["method"].endswith(at)
    ]
    lines: list[str] = []
    if not any(r["method"] == reference for r in all_runs):
        lines += ["", f"No MORSE runs at the sweeps' budget ({reference}) to pair with."]
    lines += speed_table(speed_stats(all_runs, target, reference=reference))
    groups: dict[tuple[str, str, str], list[float]] = {}
    for r in all_runs:
        groups.setdefault((r["env"], r["level"], r["method"]), []).append(float(r["success_rate"]))
    lines += captioned_table(
        "Final success (deterministic policy on fresh episodes: a sweep's pick, a run's final policy), "
        "bootstrap 95 % CI over seeds.",
        ["env", "level", "method", "success (mean)", "95 % CI", "n"],
        [
            [e, lv, m, f"{s['mean']:.3f}", f"[{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}]", str(s["n"])]
            for (e, lv, m), v in sorted(groups.items())
            for s in [summarize(v)]
        ],
    )
    return lines + paired_table(paired_stats(all_runs, reference=reference))
