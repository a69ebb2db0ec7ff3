"""``morse experiment collect``: the headline MuJoCo results, one env-step budget per env, in one report.

Experiments at different budgets live in different results files (``results/mujoco`` at 1M,
``results/mujoco_long`` at 2M, ...). This command takes one env from each file (``--take FILE ENV``),
refuses an env whose rows were run at more than one budget, an env taken twice and a (env, level, method,
seed) that appears twice, and writes ``results.json`` (the schema of ``morse experiment mujoco``, with
``sources`` and ``budgets`` added), the full report of :func:`morse.benchmarks.mujoco.write_report`, and
``headline.md``: one line per env and level, one column per method (mean, bootstrap 95 % CI, n).
``--methods`` / ``--levels`` take a subset of the rows (e.g. the jump samplers of an experiment file).

A headline table is made by one code: the taken rows must pass :func:`morse.utils.provenance.check_rows`
(no ``-dirty`` commit; one known code hash; one commit among rows written before code hashes were
recorded, which count as unknown). Otherwise the command refuses, naming the files, rows and hashes, unless
``--allow-mixed`` is given; the report then says it is mixed.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from morse.benchmarks.experiment import load_results, summarize_by
from morse.benchmarks.markdown import captioned_table
from morse.benchmarks.mujoco import LABELS, write_report
from morse.benchmarks.paired import paired_stats
from morse.utils import provenance
from morse.utils.io import atomic_write_json, atomic_write_text, command_line


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--take",
        nargs=2,
        action="append",
        required=True,
        metavar=("FILE", "ENV"),
        help="the rows of ENV in results file FILE (repeat once per env)",
    )
    p.add_argument("--out", required=True, help="folder for results.json, table.md, headline.md, figures")
    p.add_argument(
        "--methods",
        nargs="+",
        choices=list(LABELS),
        help="take only these methods' rows (default: all), e.g. the jump samplers of a comparison",
    )
    p.add_argument(
        "--levels", nargs="+", choices=["easy", "hard"], help="take only these levels' rows (default: both)"
    )
    p.add_argument(
        "--allow-mixed",
        action="store_true",
        help="accept rows of several code hashes / commits or of uncommitted (-dirty) code "
        "(the report then says it is mixed: not a headline table)",
    )


def collect(
    takes: list[tuple[str, str]],
    allow_mixed: bool = False,
    methods: list[str] | None = None,
    levels: list[str] | None = None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The finished rows of each ``(file, env)`` and one source record per take (``file``, ``env``,
    ``env_steps``, ``commits``, ``code_hashes``, the file's ``versions``).

    Args:
        takes: ``(results file, env)`` pairs.
        allow_mixed: Accept rows of mixed or unrecorded provenance (see the module docstring).
        methods: Take only these methods' rows (None: all).
        levels: Take only these levels' rows (None: all).

    Raises:
        FileNotFoundError: A file that does not exist.
        ValueError: An env taken twice, a take with no finished rows, an env whose rows differ in
            ``env_steps`` (names the budgets found), a (env, level, method, seed) seen twice, or (without
            ``allow_mixed``) rows of mixed provenance (names the files, rows, commits and hashes).
    """
    runs: list[dict[str, Any]] = []
    sources: list[dict[str, Any]] = []
    seen: set[tuple[str, str, str, int]] = set()
    for file, env in takes:
        path = Path(file)
        if not path.is_file():
            raise FileNotFoundError(f"--take {file} {env}: no results file {file}")
        if any(s["env"] == env for s in sources):
            raise ValueError(f"--take: env {env!r} taken twice (one budget per env)")
        data = load_results(path)
        rows = [
            r
            for r in data["runs"]
            if r.get("env") == env
            and "error" not in r
            and (methods is None or r.get("method") in methods)
            and (levels is None or r.get("level") in levels)
        ]
        if not rows:
            which = "".join(
                f" with {name} {vals}" for name, vals in (("methods", methods), ("levels", levels)) if vals
            )
            raise ValueError(f"--take {file} {env}: no finished rows of env {env!r}{which} in {file}")
        budgets = sorted({int(r["env_steps"]) for r in rows})
        if len(budgets) > 1:
            raise ValueError(f"--take {file} {env}: rows at {len(budgets)} budgets {budgets}; need one")
        for r in rows:
            key = (env, r["level"], r["method"], int(r["seed"]))
            if key in seen:
                raise ValueError(f"--take {file} {env}: two rows for {'/'.join(map(str, key))}")
            seen.add(key)
        runs += rows
        commits = sorted({str(r.get("commit", "?"))[:7] for r in rows})
        hashes = sorted({str(r.get("code_hash", "unknown")) for r in rows})
        sources.append(
            {
                "file": str(path),
                "env": env,
                "env_steps": budgets[0],
                "commits": commits,
                "code_hashes": hashes,
                "versions": data.get("versions"),
            }
        )
    provenance.check_rows(
        _tagged(runs, sources),
        "morse experiment collect",
        allow_mixed,
        hint="A headline table is made at one clean commit: re-run the rows at one commit, or pass "
        "--allow-mixed for a report marked mixed",
    )
    return runs, sources


def _tagged(runs: list[dict[str, Any]], sources: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``runs`` keyed ``FILE: KEY`` (for an error that names the file of each row)."""
    files = {s["env"]: s["file"] for s in sources}
    return [{**r, "key": f"{files.get(r.get('env'), '?')}: {r.get('key', '?')}"} for r in runs]


def _short(steps: int) -> str:
    return f"{steps / 1e6:.1f}M" if steps >= 100_000 else str(steps)


def _budget(steps: int) -> str:
    return f"{_short(steps)} ({steps:,} env steps)"


def headline_table(summary: list[dict[str, Any]], sources: list[dict[str, Any]]) -> list[str]:
    """Markdown lines: one row per (env, level), one column per method present."""
    methods = [m for m in LABELS if any(s["method"] == m for s in summary)]
    rows = []
    for src in sources:
        for level in ("hard", "easy"):
            cells = {s["method"]: s for s in summary if (s["env"], s["level"]) == (src["env"], level)}
            if not cells:
                continue
            row = [src["env"], level, _short(src["env_steps"])]
            for m in methods:
                s = cells.get(m)
                row.append(
                    "-"
                    if s is None
                    else f"{s['mean']:.3f} [{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}] ({s['n']})"
                )
            rows.append(row)
    return captioned_table(
        "Success of the final policy on 100 fresh episodes: mean over seeds [bootstrap 95 % CI] (n seeds), "
        "one env-step budget per env, identical across the methods of a row.",
        ["env", "level", "budget", *methods],
        rows,
    )


ABLATIONS = tuple(m for m in LABELS if m.startswith("wo/ "))  # Sec. 5.2.3, in the order of LABELS


def targets_table(
    summary: list[dict[str, Any]], paired: list[dict[str, Any]], sources: list[dict[str, Any]]
) -> list[str]:
    """Markdown lines: issue 4's targets per env, computed from the summary and the paired rows.

    Columns: MORSE / Oracle on Hard (target >= 0.9), MORSE - Gradient on Hard paired by seed, the change of
    Gradient's and MORSE's mean from Easy to Hard (the paper: Gradient degrades, MORSE does not), and how
    many ablations are below MORSE on the mean and by a paired 95 % CI above 0.
    """

    def mean(env: str, level: str, method: str) -> float | None:
        s = [r["mean"] for r in summary if (r["env"], r["level"], r["method"]) == (env, level, method)]
        return s[0] if s else None

    def pair(env: str, method: str) -> dict[str, Any] | None:
        p = [r for r in paired if (r["env"], r["level"], r["method"]) == (env, "hard", method)]
        return p[0] if p else None

    def change(env: str, method: str) -> str:
        e, h = mean(env, "easy", method), mean(env, "hard", method)
        return "-" if e is None or h is None else f"{e:.3f} -> {h:.3f}"

    rows = []
    for src in sources:
        env = src["env"]
        m, o = mean(env, "hard", "MORSE"), mean(env, "hard", "Oracle")
        ratio = "-" if m is None or not o else f"{m / o:.2f} ({'met' if m >= 0.9 * o else 'missed'})"
        g = pair(env, "Gradient")
        vs_g = "-" if g is None else f"{g['diff']:+.3f} [{g['ci95'][0]:+.3f}, {g['ci95'][1]:+.3f}] ({g['n']})"
        abl = [a for a in ABLATIONS if mean(env, "hard", a) is not None and m is not None]
        below_mean = sum(mean(env, "hard", a) < m for a in abl)
        below_ci = sum((p := pair(env, a)) is not None and p["ci95"][0] > 0 for a in abl)
        ablations = "-" if not abl else f"{below_mean} / {len(abl)}, {below_ci} / {len(abl)}"
        rows.append([env, ratio, vs_g, change(env, "Gradient"), change(env, "MORSE"), ablations])
    return captioned_table(
        "Targets (issue 4) at these budgets. MORSE / Oracle: ratio of the Hard means (target >= 0.9). "
        "MORSE - Gradient: Hard, paired by seed, bootstrap 95 % CI (n seeds). Easy -> Hard: change of the "
        "mean (the paper: Gradient degrades, MORSE does not). Ablations below MORSE: on the Hard mean, "
        "and with the paired 95 % CI of MORSE - ablation above 0.",
        [
            "env",
            "MORSE / Oracle",
            "MORSE - Gradient",
            "Gradient easy -> hard",
            "MORSE easy -> hard",
            "ablations below MORSE (mean, paired CI)",
        ],
        rows,
    )


def run(args: argparse.Namespace) -> int:
    runs, sources = collect([tuple(t) for t in args.take], args.allow_mixed, args.methods, args.levels)
    rows_from = provenance.check_rows(_tagged(runs, sources), "morse experiment collect", allow_mixed=True)
    versions = [s["versions"] for s in sources]
    out, command = Path(args.out), command_line(args)
    data = {
        "command": command,
        **provenance.current(),
        "provenance": rows_from,
        # The package versions of the rows, when every source file recorded the same (else per source).
        "versions": versions[0] if versions and all(v == versions[0] for v in versions) else None,
        "sources": sources,
        "budgets": {s["env"]: s["env_steps"] for s in sources},
        "runs": runs,
        "summary": summarize_by(["env", "level", "method"])(runs),
    }
    atomic_write_json(out / "results.json", data, indent=None)
    write_report(data, out, command, allow_mixed=True, source="morse experiment collect")  # checked above
    title = f"# {', '.join(s['env'] for s in sources)}: one budget per env"
    if args.methods or args.levels:
        title += " (" + "; ".join(", ".join(v) for v in (args.levels, args.methods) if v) + ")"
    lines = [title, "", provenance.describe(rows_from)]
    lines += headline_table(data["summary"], sources)
    lines += [*targets_table(data["summary"], paired_stats(runs), sources), ""]
    lines += [
        f"- {s['env']}: `{s['file']}`, {_budget(s['env_steps'])}, commits {', '.join(s['commits'])}, "
        f"code hashes {', '.join(s['code_hashes'])}"
        for s in sources
    ]
    lines += ["", f"Command: `{command}`."]
    atomic_write_text(out / "headline.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0
