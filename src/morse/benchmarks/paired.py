"""Paired comparison with a reference method: seed by seed, since a seed fixes the initial weights.

The runs of one experiment give every method the same seeds, and a seed fixes a run's initial weight vector
and its policy initialisation, so ``success(reference, s) - success(method, s)`` removes the luck of the
start that dominates the spread of either method alone. :func:`paired_stats` reports the mean of those
differences with a percentile-bootstrap 95 % CI over seeds, and the wins / ties / losses of the reference:
with 8 seeds the bootstrap interval is narrow-biased, so read it next to the counts.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np

from morse.benchmarks.markdown import captioned_table
from morse.utils.stats import bootstrap_ci

T = TypeVar("T")


def difference_stats(d: np.ndarray, seeds: list[int] | None = None) -> dict[str, Any]:
    """Mean of per-seed differences ``d`` (shape ``[n]``) with its bootstrap 95 % CI, ``n``, the ``seeds``
    (when given), and the counts of positive / zero / negative differences (``wins``, ``ties``, ``losses``
    of the first term)."""
    d = np.asarray(d, dtype=np.float64)
    return {
        "diff": float(d.mean()),
        "ci95": list(bootstrap_ci(d)),
        "n": int(d.size),
        **({} if seeds is None else {"seeds": seeds}),
        "wins": int((d > 0).sum()),
        "ties": int((d == 0).sum()),
        "losses": int((d < 0).sum()),
    }


def difference_cells(r: dict[str, Any]) -> list[str]:
    """Formatted ``diff``, ``ci95``, ``n`` and ``wins / ties / losses`` of a :func:`difference_stats` row."""
    return [
        f"{r['diff']:+.3f}",
        f"[{r['ci95'][0]:+.3f}, {r['ci95'][1]:+.3f}]",
        str(r["n"]),
        f"{r['wins']} / {r['ties']} / {r['losses']}",
    ]


def seed_cells(
    runs: Sequence[dict[str, Any]], value: Callable[[dict[str, Any]], T | None]
) -> dict[tuple[str, str, str], dict[int, T]]:
    """``value(row)`` of each result row, by (env, level, method) and then by seed.

    Rows with an ``error``, and rows whose ``value`` is ``None``, are skipped.

    Raises:
        ValueError: Two rows for the same (env, level, method, seed) (names them): a pairing would be
            ambiguous.
    """
    by: dict[tuple[str, str, str], dict[int, T]] = {}
    for r in runs:
        v = None if "error" in r else value(r)
        if v is None:
            continue
        cell = by.setdefault((r["env"], r["level"], r["method"]), {})
        if r["seed"] in cell:
            raise ValueError(f"two rows for {r['env']}/{r['level']}/{r['method']} seed {r['seed']}")
        cell[r["seed"]] = v
    return by


def paired_stats(runs: Sequence[dict[str, Any]], reference: str = "MORSE") -> list[dict[str, Any]]:
    """``reference`` minus each other method, over the seeds both ran, per (env, level).

    Args:
        runs: Result rows with ``env``, ``level``, ``method``, ``seed`` and ``success_rate`` (rows with an
            ``error`` are skipped).
        reference: The method every other one is compared with.

    Returns:
        One row per (env, level, method) sharing at least one seed with the reference: ``diff`` (mean of
        reference - method), ``ci95``, ``n`` (shared seeds), ``seeds``, and the reference's ``wins``,
        ``ties`` and ``losses``.

    Raises:
        ValueError: Two rows for the same (env, level, method, seed) (names them): a pairing would be
            ambiguous.
    """
    by = seed_cells(runs, lambda r: float(r["success_rate"]))
    rows = []
    for (env, level, method), cell in sorted(by.items()):
        ref = by.get((env, level, reference))
        if method == reference or ref is None:
            continue
        seeds = sorted(set(cell) & set(ref))
        if not seeds:
            continue
        d = np.array([ref[s] - cell[s] for s in seeds])
        rows.append(
            {"env": env, "level": level, "reference": reference, "method": method}
            | difference_stats(d, seeds)
        )
    return rows


def paired_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Markdown lines for :func:`paired_stats` rows (empty when there are none)."""
    ref = rows[0]["reference"] if rows else ""
    return captioned_table(
        f"Paired by seed: success of {ref} minus the method's, on the seeds both ran (bootstrap 95 % CI "
        f"over seeds); wins / ties / losses of {ref}.",
        ["env", "level", "method", f"{ref} - method (mean)", "95 % CI", "n", "wins / ties / losses"],
        [[r["env"], r["level"], r["method"], *difference_cells(r)] for r in rows],
    )
