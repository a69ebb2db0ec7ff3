"""The bootstrap CI behind every aggregate we report: coverage, reproducibility, and refusal of bad input."""

from __future__ import annotations

import numpy as np
import pytest

from morse.utils.stats import bootstrap_ci, summarize


def test_interval_brackets_the_mean_and_is_reproducible():
    x = np.random.default_rng(3).normal(0.4, 0.2, size=12)
    lo, hi = bootstrap_ci(x, seed=5)
    assert x.min() <= lo < x.mean() < hi <= x.max()
    assert bootstrap_ci(x, seed=5) == (lo, hi)
    assert bootstrap_ci(x, seed=6) != (lo, hi)


def test_interval_narrows_with_more_samples():
    rng = np.random.default_rng(0)
    widths = [np.subtract(*bootstrap_ci(rng.normal(size=n))[::-1]) for n in (5, 50, 500)]
    assert widths[0] > widths[1] > widths[2] > 0


def test_coverage_is_near_the_nominal_level():
    """Over 300 samples of n = 20 from N(0.3, 1), the 95 % interval holds the true mean 88-99 % of the time
    (the percentile bootstrap undercovers a little at small n; a broken resampling would be far off)."""
    rng = np.random.default_rng(1)
    hits = 0
    for _ in range(300):
        lo, hi = bootstrap_ci(rng.normal(0.3, 1.0, size=20), n_boot=2000)
        hits += lo <= 0.3 <= hi
    assert 0.88 <= hits / 300 <= 0.99


def test_a_lower_level_gives_a_narrower_interval():
    x = np.random.default_rng(2).uniform(size=30)
    lo95, hi95 = bootstrap_ci(x, level=0.95)
    lo50, hi50 = bootstrap_ci(x, level=0.5)
    assert lo95 < lo50 < hi50 < hi95


def test_degenerate_samples():
    assert bootstrap_ci([0.7]) == (0.7, 0.7)
    assert bootstrap_ci([1.0, 1.0, 1.0]) == (1.0, 1.0)


@pytest.mark.parametrize("bad", [[], [0.5, float("nan")], [float("inf"), 1.0]])
def test_empty_or_non_finite_values_are_refused(bad):
    with pytest.raises(ValueError, match="bootstrap_ci"):
        bootstrap_ci(bad)


def test_summarize_reports_mean_population_std_ci_and_n():
    out = summarize([0.0, 1.0, 1.0, 1.0])
    assert out["mean"] == 0.75 and out["n"] == 4
    assert out["std"] == pytest.approx(np.std([0.0, 1.0, 1.0, 1.0]))  # ddof = 0
    lo, hi = out["ci95"]
    assert 0.0 <= lo <= 0.75 <= hi <= 1.0
