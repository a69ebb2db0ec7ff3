"""The quadcopter's criteria from episode statistics: 95th percentiles, rounded up, survival required."""

from __future__ import annotations

import numpy as np

from morse.benchmarks.quadcopter_calibration import _round_up, calibration_entry, criteria, success


def test_round_up_keeps_two_significant_digits_and_never_rounds_down():
    assert _round_up(0.4462) == 0.45
    assert _round_up(347.38) == 350.0
    assert _round_up(6.0) == 6.0
    assert _round_up(0.0123) == 0.013


def test_limits_sit_at_the_95th_percentile_of_surviving_episodes():
    rng = np.random.default_rng(0)
    n = 400
    stats = np.column_stack(
        [np.ones(n), rng.uniform(0, 0.5, n), rng.uniform(2, 8, n), rng.uniform(250, 350, n)]
    )
    stats[:40, 0] = 0.0  # crashed episodes: their (large) values must not move the limits
    stats[:40, 1:] = 1e6
    crit = criteria(stats)
    for j, key in enumerate(("distance", "lin_vel", "ang_vel")):
        q = np.quantile(stats[40:, j + 1], 0.95)
        assert q <= crit[key] <= q * 1.1
    rate = success(stats, crit)
    assert 0.9 * 0.8 <= rate <= 0.9  # crashed ones fail; about 0.95^3 of the rest pass all three
    assert success(stats, {**crit, "ang_vel": 0.0}) == 0.0


def _stats(rng, n, ang):
    return np.column_stack([np.ones(n), rng.uniform(0, 0.5, n), rng.uniform(2, 8, n), rng.uniform(*ang, n)])


def test_criteria_pool_the_seeds_final_policies_and_judge_each_seed_by_them():
    rng = np.random.default_rng(1)
    calm, spinning = _stats(rng, 400, (150, 250)), _stats(rng, 400, (300, 450))
    curves = {
        100: [(10, _stats(rng, 200, (900, 1000))), (20, calm)],
        101: [(10, calm[:200]), (20, spinning)],
    }
    entry = calibration_entry(curves)
    pooled_q = np.quantile(np.concatenate([calm, spinning])[:, 3], 0.95)
    assert pooled_q <= entry["recalibrated"]["ang_vel"] <= pooled_q * 1.1  # not seed 100's alone
    assert entry["seeds"] == [100, 101] and entry["episodes"] == 800
    by_seed = {s["seed"]: s for s in entry["per_seed"]}
    assert by_seed[100]["curve"][0]["success"] == 0.0 and by_seed[100]["steps_to_80"] == 20
    assert by_seed[101]["steps_to_80"] == 10  # its early, calm policy already passes
    assert entry["steps_to_80"] == 20  # the budget must suit every seed
    assert entry["passes_floor"] == (min(s["oracle_success"] for s in entry["per_seed"]) >= 0.8)
