"""``morse experiment compare``: one setting against its baseline, seed by seed, across two results files.

A setting (``--set freeze_at_success=0.95``, ``--set jump_floor_below=0.5``, ...) is run into its own
results file with the same env, level, method, seeds and budget as a baseline experiment. Runs are
deterministic per seed, so a pair of runs is identical until the setting first changes a decision: the
``same_until`` column (the number of leading curve rows the two runs share) says where that was; a pair that
parts before the setting could act was not comparable bit for bit (other code, other budget). The report
gives each seed's success in both files and the mean of ``new - base`` with a bootstrap 95 % CI over seeds
(:func:`morse.benchmarks.paired.difference_stats`), and the wins / ties / losses of the new setting.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from morse.benchmarks.markdown import captioned_table
from morse.benchmarks.paired import difference_cells, difference_stats
from morse.utils import provenance
from morse.utils.io import atomic_write_json, atomic_write_text, command_line, read_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--base", required=True, help="results.json of the baseline experiment")
    p.add_argument("--new", required=True, help="results.json of the runs with the setting under test")
    p.add_argument("--out", required=True, help="folder for compare.json and compare.md")


def _rows(path: Path) -> dict[tuple[str, str, str, int], dict[str, Any]]:
    if not path.is_file():
        raise FileNotFoundError(f"no results file {path}")
    data = read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("runs"), list):
        raise ValueError(f"{path} has no 'runs' list: not a results file of 'morse experiment'")
    out: dict[tuple[str, str, str, int], dict[str, Any]] = {}
    for r in data["runs"]:
        if "error" in r or "success_rate" not in r:
            continue
        key = (r.get("env", "-"), r.get("level", "-"), r["method"], int(r["seed"]))
        if key in out:
            raise ValueError(f"{path}: two rows for {'/'.join(map(str, key))}")
        out[key] = r
    return out


def _same_until(a: Sequence[Any], b: Sequence[Any]) -> int:
    """How many leading curve rows two runs share."""
    n = 0
    for x, y in zip(a, b, strict=False):
        if x != y:
            break
        n += 1
    return n


def compare_runs(base: dict[tuple, dict[str, Any]], new: dict[tuple, dict[str, Any]]) -> dict[str, Any]:
    """Pair the rows of two results files by (env, level, method, seed).

    Returns:
        ``{"seeds": [...], "groups": [...]}``: one seed row per shared key (``base``, ``new``, ``diff``,
        ``same_until``, ``curve_rows``, both ``jumps`` and ``overrides``) and one group per (env, level,
        method) with ``diff`` (mean of new - base), ``ci95``, ``n``, ``wins``, ``ties``, ``losses``.

    Raises:
        ValueError: The files share no (env, level, method, seed).
    """
    shared = sorted(set(base) & set(new))
    if not shared:
        raise ValueError("the two results files share no (env, level, method, seed): nothing to compare")
    seeds = []
    for key in shared:
        b, n = base[key], new[key]
        seeds.append(
            {
                "env": key[0],
                "level": key[1],
                "method": key[2],
                "seed": key[3],
                "base": float(b["success_rate"]),
                "new": float(n["success_rate"]),
                "diff": float(n["success_rate"]) - float(b["success_rate"]),
                "same_until": _same_until(b.get("curve") or [], n.get("curve") or []),
                "curve_rows": len(n.get("curve") or []),
                "base_jumps": b.get("jumps"),
                "new_jumps": n.get("jumps"),
                "base_overrides": b.get("overrides"),
                "new_overrides": n.get("overrides"),
                "base_commit": b.get("commit"),
                "new_commit": n.get("commit"),
                "base_code_hash": b.get("code_hash"),
                "new_code_hash": n.get("code_hash"),
            }
        )
    groups = []
    for cell in sorted({(s["env"], s["level"], s["method"]) for s in seeds}):
        d = np.array([s["diff"] for s in seeds if (s["env"], s["level"], s["method"]) == cell])
        groups.append({"env": cell[0], "level": cell[1], "method": cell[2]} | difference_stats(d))
    return {"seeds": seeds, "groups": groups}


SEED_HEADER = [
    *("env", "level", "method", "seed", "base", "new", "new - base", "same until", "jumps (base, new)"),
    *("base overrides", "new overrides"),
]


def _fmt_overrides(o: dict[str, Any] | None) -> str:
    return ", ".join(f"{k}: {v}" for k, v in sorted((o or {}).items())) or "-"


def compare_table(result: dict[str, Any], base: str, new: str) -> list[str]:
    """Markdown lines: the per-group summary, then every seed."""
    lines = [f"# `{new}` against `{base}`"]
    lines += captioned_table(
        "Mean of new - base success over the shared seeds (bootstrap 95 % CI over seeds); wins / ties / "
        "losses of the new setting.",
        ["env", "level", "method", "new - base (mean)", "95 % CI", "n", "wins / ties / losses"],
        [[g["env"], g["level"], g["method"], *difference_cells(g)] for g in result["groups"]],
    )
    lines += captioned_table(
        "Per seed. same until: leading curve rows (iterations) the two runs share - where the setting first "
        "changed a decision. A pair that parts before the setting could act (e.g. before the first check, "
        "or before success first saturated) ran other code or another budget: not comparable bit for bit.",
        SEED_HEADER,
        [
            [
                s["env"],
                s["level"],
                s["method"],
                str(s["seed"]),
                f"{s['base']:.2f}",
                f"{s['new']:.2f}",
                f"{s['diff']:+.2f}",
                f"{s['same_until']} / {s['curve_rows']}",
                f"{s['base_jumps']}, {s['new_jumps']}",
                _fmt_overrides(s["base_overrides"]),
                _fmt_overrides(s["new_overrides"]),
            ]
            for s in result["seeds"]
        ],
    )
    return lines


def run(args: argparse.Namespace) -> int:
    base, new, out = Path(args.base), Path(args.new), Path(args.out)
    result = compare_runs(_rows(base), _rows(new))
    meta = {"command": command_line(args), **provenance.current(), "base": str(base), "new": str(new)}
    lines = [*compare_table(result, str(base), str(new)), "", f"Command: `{meta['command']}`."]
    atomic_write_json(out / "compare.json", {**meta, **result})
    atomic_write_text(out / "compare.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0
