"""The report of ``morse experiment dr``, from the rows of its ``results.json``.

It owns the ``summary`` stored in the results file (:func:`summary_rows`: per env, level and weight source,
then the paired MORSE - Oracle differences by seed) and ``table.md`` (:func:`write_report`); the rows
themselves come from :func:`morse.benchmarks.dr_stage2.run_stage2`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from morse.benchmarks.markdown import captioned_table
from morse.benchmarks.paired import difference_cells, paired_stats
from morse.utils import provenance
from morse.utils.io import atomic_write_text
from morse.utils.stats import summarize

METRICS = ("success_dr", "success_nominal", "final_return")


def summary_rows(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (env, level, method): ``n``, ``seeds`` and ``{mean, std, ci95, n}`` of each of :data:`METRICS`;
    then per (env, level) the paired MORSE - Oracle differences (``method: "MORSE - Oracle"``)."""
    out: list[dict[str, Any]] = []
    groups = sorted({(r["env"], r["level"], r["method"]) for r in runs})
    for env, level, method in groups:
        g = [r for r in runs if (r["env"], r["level"], r["method"]) == (env, level, method)]
        row: dict[str, Any] = {"env": env, "level": level, "method": method, "n": len(g)}
        row["seeds"] = sorted(r["seed"] for r in g)
        for m in METRICS:
            vals = [r[m] for r in g if r.get(m) is not None]
            row[m] = summarize(vals) if vals else None
        out.append(row)
    for pair in paired(runs):
        out.append(pair)
    return out


def paired(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (env, level): MORSE - Oracle of ``success_dr`` and ``success_nominal`` over the seeds both ran
    (:func:`morse.benchmarks.paired.paired_stats`: mean, bootstrap 95 % CI, n, wins / ties / losses)."""
    by: dict[tuple[str, str], dict[str, Any]] = {}
    for metric in ("success_dr", "success_nominal"):
        rows = [{**r, "success_rate": r[metric]} for r in runs]
        for p in paired_stats(rows, reference="MORSE"):
            if p["method"] != "Oracle":
                continue
            cell = by.setdefault(
                (p["env"], p["level"]), {"env": p["env"], "level": p["level"], "method": "MORSE - Oracle"}
            )
            cell[metric] = {k: p[k] for k in ("diff", "ci95", "n", "seeds", "wins", "ties", "losses")}
    return [by[k] for k in sorted(by)]


def _ci(s: dict[str, Any] | None, fmt: str = ".3f") -> tuple[str, str]:
    if s is None:
        return "-", "-"
    return f"{s['mean']:{fmt}}", f"[{s['ci95'][0]:{fmt}}, {s['ci95'][1]:{fmt}}]"


def write_report(data: dict[str, Any], out: Path, allow_mixed: bool = False) -> None:
    """``table.md``: per env, level and weight source the mean success under randomisation and on the
    nominal env and the final training return, with bootstrap 95 % CIs and n; the paired MORSE - Oracle
    differences; the per-seed rows with their stage-1 runs.

    Raises:
        ValueError: Rows of mixed or unrecorded provenance without ``allow_mixed`` (nothing is written).
    """
    runs = [r for r in data["runs"] if "error" not in r]
    rows_from = provenance.check_rows(
        runs,
        str(out / "results.json"),
        allow_mixed,
        hint="Re-run them at one clean commit, or pass --allow-mixed for a report marked mixed",
    )
    summary = summary_rows(runs)
    commands = sorted({r["command"] for r in runs}) or [data["command"]]
    settings = sorted(
        {json.dumps({k: r["settings"][k] for k in ("steps", "ranges", "eval_episodes")}) for r in runs}
    )
    lines = [
        "# Domain randomisation: stage 2 with Oracle or MORSE weights (SB3 PPO)",
        "",
        provenance.describe(rows_from),
        "",
        "Stage 1 (MORSE, without randomisation) is the listed run of each seed; stage 2 trains SB3 PPO on "
        "the shaped reward of each weight source under domain randomisation (masses, friction, damping drawn "
        "per episode as factors of the nominal values) and evaluates the deterministic policy on fresh "
        "episodes under randomisation (DR) and on the nominal env. Final return: mean shaped return (the "
        "row's own weights, so not comparable across sources) of the training episodes in the last 10 % of "
        "the steps.",
        "",
        "Commands:",
        "",
        *(f"- `{c}`" for c in commands),
        "",
        "Settings: " + "; ".join(f"`{s}`" for s in settings),
        "",
        "| env | level | weights | success DR (mean) | 95 % CI | success nominal (mean) | 95 % CI "
        "| final return | n |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        if s["method"] == "MORSE - Oracle":
            continue
        dr, nom = _ci(s["success_dr"]), _ci(s["success_nominal"])
        ret = "-" if s["final_return"] is None else f"{s['final_return']['mean']:.1f}"
        lines.append(
            f"| {s['env']} | {s['level']} | {s['method']} | {dr[0]} | {dr[1]} | {nom[0]} | {nom[1]} | {ret} "
            f"| {s['n']} |"
        )
    pairs = [s for s in summary if s["method"] == "MORSE - Oracle"]
    lines += captioned_table(
        "Paired by seed: success of MORSE's weights minus the Oracle's, on the seeds both ran (bootstrap "
        "95 % CI over seeds); wins / ties / losses of MORSE.",
        ["env", "level", "evaluation", "MORSE - Oracle (mean)", "95 % CI", "n", "wins / ties / losses"],
        [
            [p["env"], p["level"], label, *difference_cells(p[metric])]
            for p in pairs
            for metric, label in (("success_dr", "DR"), ("success_nominal", "nominal"))
            if metric in p
        ],
    )
    lines += captioned_table(
        "Per seed (stage-1 run: its directory, commit and stage-1 success rate; resumes: restarts from a "
        "checkpoint, each from fresh resets).",
        ["env", "level", "weights", "seed", "success DR", "success nominal", "stage-1 run", "resumes"],
        [
            [
                r["env"],
                r["level"],
                r["method"],
                str(r["seed"]),
                f"{r['success_dr']:.2f}",
                f"{r['success_nominal']:.2f}",
                _stage1_cell(r.get("stage1")),
                str(len(r.get("resumes") or [])),
            ]
            for r in sorted(runs, key=lambda r: (r["env"], r["level"], r["seed"], r["method"]))
        ],
    )
    errors = [r for r in data["runs"] if "error" in r]
    if errors:
        lines += ["", "Failed runs (re-run the command to retry them):", ""]
        lines += [f"- {r['key']}: {r['error']}" for r in errors]
    atomic_write_text(out / "table.md", "\n".join(lines) + "\n")


def _stage1_cell(s1: dict[str, Any] | None) -> str:
    if not s1:
        return "-"
    rate = s1.get("success_rate")
    rate_s = "?" if rate is None else f"{rate:.2f}"
    return f"`{Path(s1['run_dir']).name}` ({str(s1.get('commit'))[:7]}, {s1['which']}, success {rate_s})"
