"""Env steps to a success level: first crossings, censoring at the budget, pairing with the reference."""

from __future__ import annotations

import pytest

from morse.benchmarks.speed import first_crossing, speed_stats, speed_table


def test_first_crossing_counts_steps_of_earlier_trials():
    a = [[100, 0.1], [200, 0.5]]
    b = [[100, 0.7], [200, 0.85]]
    assert first_crossing([a, b], 0.8) == 400
    assert first_crossing([b], 0.8) == 200
    assert first_crossing([a], 0.8) is None
    assert first_crossing([], 0.8) is None
    assert first_crossing([[[100, None], [200, 0.9]]], 0.8) == 200


def _row(method, seed, successes, step=1_000_000):
    curve = [[step * (i + 1), s, None, [1.0], None] for i, s in enumerate(successes)]
    return {"env": "hopper", "level": "hard", "method": method, "seed": seed, "env_steps": curve[-1][0],
            "curve": curve}  # fmt: skip


def test_speed_stats_censors_unreached_runs_at_their_budget_and_pairs_by_seed():
    runs = [
        _row("MORSE", 0, [0.0, 0.9, 1.0]),  # 2M
        _row("MORSE", 1, [0.85, 1.0, 1.0]),  # 1M
        _row("wo/ Gradient", 0, [0.0, 0.0, 0.0, 0.95]),  # 4M
        _row("wo/ Gradient", 1, [0.0, 0.1, 0.2]),  # never: counted at its budget, 3M
        _row("wo/ Gradient", 2, [0.9]),  # no MORSE run on seed 2: not paired
        {"env": "hopper", "level": "hard", "method": "MORSE", "seed": 5, "error": "boom"},
    ]
    rows = {r["method"]: r for r in speed_stats(runs)}
    m, g = rows["MORSE"], rows["wo/ Gradient"]
    assert m["steps"] == [2e6, 1e6] and m["reached"] == 2 and m["mean"] == 1.5e6 and "paired" not in m
    assert g["seeds"] == [0, 1, 2] and g["steps"] == [4e6, None, 1e6] and g["reached"] == 2
    assert g["mean"] == pytest.approx(8e6 / 3)
    p = g["paired"]
    assert p["seeds"] == [0, 1] and p["diff"] == pytest.approx(2e6)
    assert (p["wins"], p["ties"], p["losses"]) == (2, 0, 0)
    assert p["ci95"][0] <= p["diff"] <= p["ci95"][1]

    lines = speed_table(list(rows.values()))
    assert "80%" in lines[1] and "method - MORSE (M)" in lines[3]
    assert "| hopper | hard | MORSE | 2/2 | 1.50 | [1.00, 2.00] | 2.00 1.00 |  |  |  |  |" in lines
    assert any(x.startswith("| hopper | hard | wo/ Gradient | 2/3 | 2.67 |") for x in lines)
    assert any(x.endswith("| 4.00 - 1.00 | +2.000 | [+2.000, +2.000] | 2 | 2 / 0 / 0 |") for x in lines)


def test_speed_stats_refuses_bad_input():
    with pytest.raises(ValueError, match="target"):
        speed_stats([], target=0.0)
    with pytest.raises(ValueError, match="hopper/hard/MORSE seed 0"):
        speed_stats([_row("MORSE", 0, [1.0]), _row("MORSE", 0, [0.5])])
    assert speed_stats([]) == [] and speed_table([]) == []
