"""Landing statistics: windows of tried weight vectors cut from run curves."""

from __future__ import annotations

import pytest

from morse.benchmarks.landing import landing_stats, landing_table, windows


def _curve(successes, events):
    return [
        [16384 * (i + 1), s, s, [0.0, 0.0], e] for i, (s, e) in enumerate(zip(successes, events, strict=True))
    ]


def test_event_rows_close_the_window_they_report():
    # The jump row (index 2) still reports the old vector's training (0.9): it belongs to window 0.
    curve = _curve([0.0, 0.1, 0.9, 0.0, 0.0, 0.3], [None, None, "jump", None, "return", None])
    w = windows(curve)
    assert [(x["start"], x["len"], x["kind"]) for x in w] == [
        (0, 3, "initial"),
        (3, 2, "jump"),
        (5, 1, "return"),
    ]
    assert [x["max_success"] for x in w] == [0.9, 0.0, 0.3]


def _run(seed, successes, events, method="MORSE"):
    return {
        "env": "hopper",
        "level": "hard",
        "method": method,
        "seed": seed,
        "curve": _curve(successes, events),
    }


def test_landing_rate_counts_judged_windows_and_failed_runs():
    z, j = [0.0] * 10, [None] * 9 + ["jump"]
    good = [0.0] * 5 + [0.6] * 5
    runs = [
        _run(0, z + good, j + [None] * 10),  # miss, then land: 1 / 2
        _run(1, z + z + z[:3], j + j + [None] * 3),  # miss, miss, short tail not judged: 0 / 2
        _run(2, good, [None] * 10, method="Oracle"),  # never explores: no row
    ]
    (row,) = landing_stats(runs, threshold=0.5, min_len=9)
    assert (row["method"], row["tried"], row["landed"], row["runs"]) == ("MORSE", 4, 1, 2)
    assert row["rate"] == pytest.approx(0.25)
    assert row["runs_never_landed"] == [1]
    assert row["max_tries"] == 2 and row["p_miss_all"] == pytest.approx(0.75**2)
    lines = landing_table([row])
    assert any(line.startswith("| hopper | hard | MORSE | 1 / 4 | 0.25 |") for line in lines)
    assert any("| 2 | 1 (seed 1) | 2 |" in line for line in lines)  # a count, then the seed
    lines = landing_table([row | {"runs_never_landed": [0, 3]}, row | {"runs_never_landed": []}])
    assert any("| 2 (seeds 0, 3) |" in line for line in lines) and any(
        "| 2 | - | 2 |" in line for line in lines
    )


def test_return_windows_are_not_new_tries():
    z = [0.0] * 10
    runs = [_run(0, z + z + [0.9] * 10, [None] * 9 + ["jump"] + [None] * 9 + ["return"] + [None] * 10)]
    (row,) = landing_stats(runs)
    assert (row["tried"], row["landed"]) == (2, 0)
