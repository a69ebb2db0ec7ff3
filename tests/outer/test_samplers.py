"""Jump samplers on log-scaled magnitudes: the map, the targets' spread, novelty in those units."""

from __future__ import annotations

import numpy as np
import pytest

from morse.outer.samplers import LogScaledSampler, RNDSampler, make_sampler


@pytest.mark.parametrize("box", [(0.0, 1.0), (-1.0, 1.0), (-2.0, 0.5)])
def test_the_log_map_round_trips_and_keeps_targets_in_the_box(box):
    lo, hi = np.full(3, box[0]), np.full(3, box[1])
    s = make_sampler("random", lo, hi, seed=0, space="log", decades=3.0)
    assert isinstance(s, LogScaledSampler)
    u_lo, u_hi = LogScaledSampler.scaled_box(lo, hi)
    u = np.random.default_rng(0).uniform(u_lo, u_hi, size=(500, 3))
    w = s.from_unit(u)
    assert ((w >= lo) & (w <= hi)).all()
    np.testing.assert_allclose(s.to_unit(w), u, atol=1e-12)
    m = np.where(w >= 0, hi, -lo)
    assert (np.abs(w) >= m * 1e-3 * (1 - 1e-12)).all()  # at most `decades` orders below the bound
    assert s.to_unit(np.zeros(3)).tolist() == [0.0, 0.0, 0.0]


def test_log_targets_spread_over_decades_and_reach_ratios_the_box_almost_never_draws():
    """The quadcopter's working weights: two penalties < 5 % of the distance weight."""
    lo, hi = np.zeros(3), np.ones(3)
    rng = np.random.default_rng(1)
    hist_x, hist_f = np.empty((0, 3)), np.empty(0)
    draws = {
        space: np.concatenate(
            [make_sampler("random", lo, hi, space=space).propose(hist_x, hist_f, rng) for _ in range(4000)]
        )
        for space in ("linear", "log")
    }
    logs = np.log10(draws["log"])
    for q in (0.25, 0.5, 0.75):  # log10 |w| uniform on [-3, 0]
        assert np.quantile(logs, q) == pytest.approx(-3.0 * (1 - q), abs=0.1)
    corner = {
        k: float(((d[:, 1] < 0.05 * d[:, 0]) & (d[:, 2] < 0.05 * d[:, 0])).mean()) for k, d in draws.items()
    }
    assert corner["linear"] < 0.005 and corner["log"] > 0.05


def test_signed_boxes_draw_both_signs():
    s = make_sampler("random", np.full(2, -1.0), np.full(2, 1.0), space="log")
    rng = np.random.default_rng(2)
    w = np.concatenate([s.propose(np.empty((0, 2)), np.empty(0), rng) for _ in range(2000)])
    assert 0.45 < float((w > 0).mean()) < 0.55
    assert float((np.abs(w) < 0.01).mean()) == pytest.approx(1 / 3, abs=0.05)


def test_rnd_novelty_in_log_units_leaves_the_visited_decade():
    """Visited: every weight in [0.1, 1]. In log units that is the top third of the scaled box, and the
    novel targets have some weight more than a decade below (< 0.01); in the box's own units the same
    history covers most of the box, and the novel targets go to its faces, below 0.01 on about a third."""
    lo, hi = np.zeros(4), np.ones(4)
    hist_x = np.random.default_rng(3).uniform(0.1, 1.0, size=(40, 4))
    hist_f = np.zeros(40)
    low = {}
    for space in ("linear", "log"):
        s = make_sampler("rnd", lo, hi, seed=0, space=space, normalize=True)
        rng = np.random.default_rng(4)
        picks = np.concatenate([s.propose(hist_x, hist_f, rng) for _ in range(20)])
        low[space] = float((picks.min(1) < 0.01).mean())
    assert low["log"] >= 0.9 and low["linear"] <= 0.5


def test_the_wrapped_samplers_state_round_trips_and_bad_settings_are_named():
    lo, hi = np.zeros(3), np.ones(3)
    hist_x, hist_f = np.random.default_rng(5).uniform(0, 1, size=(6, 3)), np.zeros(6)
    a = make_sampler("rnd", lo, hi, seed=7, space="log")
    a.propose(hist_x, hist_f, np.random.default_rng(0))
    b = make_sampler("rnd", lo, hi, seed=7, space="log")
    b.load_state_dict(a.state_dict())
    assert isinstance(b.inner, RNDSampler)
    np.testing.assert_array_equal(
        a.propose(hist_x, hist_f, np.random.default_rng(1)),
        b.propose(hist_x, hist_f, np.random.default_rng(1)),
    )
    with pytest.raises(ValueError, match=r"unknown sampler space 'polar'; valid choices: linear, log"):
        make_sampler("rnd", lo, hi, space="polar")
    with pytest.raises(ValueError, match=r"decades must be > 0, got 0"):
        make_sampler("random", lo, hi, space="log", decades=0)
