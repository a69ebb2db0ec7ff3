"""The calibration rule of the MuJoCo success criteria (App. A.2 with deterministic evaluation)."""

from __future__ import annotations

import numpy as np

from morse.benchmarks.calibration import criteria


def _stats(xs, a2s, survived=None):
    survived = np.ones(len(xs)) if survived is None else np.asarray(survived, dtype=float)
    return np.stack([survived, np.asarray(xs, float), np.asarray(a2s, float)], 1)


def test_x_threshold_kept_where_the_oracle_reaches_it_else_its_10th_percentile():
    xs = np.linspace(1.0, 2.0, 100)
    a2 = np.linspace(0.1, 1.0, 100)
    assert criteria("halfcheetah", _stats(xs, a2), 0.5, 6)[0] == 0.5  # every episode passes 0.5
    x_thr, _ = criteria("halfcheetah", _stats(xs, a2), 5.0, 6)  # none reaches 5
    assert x_thr == np.floor(np.quantile(xs, 0.1) * 100) / 100
    assert np.mean(xs > x_thr) >= 0.9


def test_hopper_and_walker2d_keep_the_papers_x_even_when_the_oracle_misses_it():
    xs = np.linspace(0.0, 1.0, 100)
    for env in ("hopper", "walker2d"):
        assert criteria(env, _stats(xs, np.ones(100)), 0.8, 3)[0] == 0.8


def test_control_limit_binds_at_the_95th_percentile_of_the_passing_episodes():
    xs = np.r_[np.full(90, 2.0), np.full(10, 0.0)]  # 10 episodes fail x: their actions do not count
    a2 = np.r_[np.linspace(0.5, 1.5, 90), np.full(10, 2.9)]
    _, ctrl = criteria("hopper", _stats(xs, a2), 0.8, 3)
    assert ctrl == np.ceil(np.quantile(a2[:90], 0.95) * 1000) / 1000 and ctrl < 3
    # A saturating policy gives the action dimension: reported as vacuous by the caller.
    assert criteria("hopper", _stats(np.full(10, 2.0), np.full(10, 3.0)), 0.8, 3)[1] == 3.0
