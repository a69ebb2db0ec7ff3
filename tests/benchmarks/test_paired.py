"""Paired (seed-by-seed) comparison of each method with the reference."""

from __future__ import annotations

import pytest

from morse.benchmarks.paired import paired_stats, paired_table


def _row(method: str, seed: int, success: float, env: str = "hopper", **kw) -> dict:
    return {"env": env, "level": "hard", "method": method, "seed": seed, "success_rate": success, **kw}


def test_differences_are_taken_on_shared_seeds_only():
    runs = [
        *(_row("MORSE", s, x) for s, x in enumerate([1.0, 0.9, 0.5, 1.0])),
        *(_row("wo/ Gradient", s, x) for s, x in enumerate([0.8, 0.9, 0.7])),  # seed 3 missing
        _row("wo/ Gradient", 4, 0.0),  # no MORSE run on seed 4: not paired
        _row("wo/ Gradient", 5, 0.0, error="RuntimeError: x"),
        _row("Oracle", 0, 1.0, env="walker2d"),  # no reference in that env: no row
    ]
    (row,) = paired_stats(runs)
    assert row["method"] == "wo/ Gradient" and row["seeds"] == [0, 1, 2] and row["n"] == 3
    assert row["diff"] == pytest.approx((0.2 + 0.0 - 0.2) / 3)
    assert (row["wins"], row["ties"], row["losses"]) == (1, 1, 1)
    assert row["ci95"][0] <= row["diff"] <= row["ci95"][1]
    assert any("| 1 / 1 / 1 |" in x for x in paired_table([row]))
    assert paired_table([]) == []


def test_a_consistent_gap_has_a_ci_away_from_zero():
    runs = [_row("MORSE", s, 1.0) for s in range(8)] + [_row("X", s, 0.9 - 0.01 * s) for s in range(8)]
    (row,) = paired_stats(runs)
    assert row["ci95"][0] > 0.05 and row["wins"] == 8


def test_duplicate_rows_are_refused_naming_the_cell():
    with pytest.raises(ValueError, match="hopper/hard/MORSE seed 0"):
        paired_stats([_row("MORSE", 0, 1.0), _row("MORSE", 0, 0.5)])
