"""Outer-loop overhead from the timing that runs record."""

from __future__ import annotations

import pytest

from morse.benchmarks.timing import overhead_stats, overhead_table


def _row(method: str, seed: int, epoch_s: float | None, outer_s: float | None, **kw) -> dict:
    return {
        "env": "hopper",
        "level": "hard",
        "method": method,
        "seed": seed,
        "key": f"{method}/s{seed}",
        "epoch_s": epoch_s,
        "outer_s": outer_s,
        **kw,
    }


def test_overhead_is_outer_time_over_the_rest_per_run():
    runs = [
        _row("MORSE", 1, 110.0, 10.0),
        _row("MORSE", 0, 105.0, 5.0),
        _row("MORSE", 2, None, None),  # older code: no timing, skipped
        _row("MORSE", 3, 100.0, 50.0, error="RuntimeError: boom"),  # failed run, skipped
        _row("Oracle", 0, 100.0, 0.0),  # no outer loop: no row
    ]
    (row,) = overhead_stats(runs)
    assert row["method"] == "MORSE" and row["seeds"] == [0, 1]
    assert row["per_run"] == pytest.approx([0.05, 0.10])
    assert row["overhead"]["mean"] == pytest.approx(0.075) and row["overhead"]["n"] == 2
    assert row["outer_s"] == 15.0 and row["epoch_s"] == 215.0
    lines = overhead_table([row])
    assert any("| hopper | hard | MORSE | 7.5 % |" in x for x in lines)
    assert overhead_table([]) == []


def test_impossible_timing_is_refused_naming_the_run():
    with pytest.raises(ValueError, match="MORSE/s4"):
        overhead_stats([_row("MORSE", 4, 10.0, 12.0)])
