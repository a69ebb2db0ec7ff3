"""The performance-gated exploration trigger (Alg. 1): explore iff stalled, with probability 1 - P."""

from __future__ import annotations

import numpy as np
import pytest

from morse.outer.trigger import ExplorationTrigger


def _rate(trigger: ExplorationTrigger, perf: float, prev: float | None, n: int = 2000) -> float:
    rng = np.random.default_rng(0)
    return float(np.mean([trigger.should_explore(perf, prev, rng) for _ in range(n)]))


def test_never_fires_at_full_performance() -> None:
    assert _rate(ExplorationTrigger(0.01), 1.0, 1.0) == 0.0
    assert _rate(ExplorationTrigger(0.01), 1.0, None) == 0.0
    assert _rate(ExplorationTrigger(0.01, min_prob=0.5), 1.0, 1.0) == 0.0


def test_always_fires_at_zero_performance_when_improvement_is_low() -> None:
    assert _rate(ExplorationTrigger(0.01), 0.0, 0.0) == 1.0
    assert _rate(ExplorationTrigger(0.01), 0.0, None) == 1.0  # first check: improvement counts as 0
    assert _rate(ExplorationTrigger(0.01), 0.0, 0.005) == 1.0  # a drop is low improvement too


def test_does_not_fire_when_improvement_reaches_alpha() -> None:
    assert _rate(ExplorationTrigger(0.01), 0.3, 0.29) == 0.0  # improvement = alpha
    assert _rate(ExplorationTrigger(0.01), 0.5, 0.1) == 0.0
    # Below a larger alpha the same improvement no longer blocks the jump: it fires with prob. 1 - P.
    assert _rate(ExplorationTrigger(0.2), 0.25, 0.1) == pytest.approx(0.75, abs=0.03)


def test_fires_with_probability_one_minus_performance() -> None:
    assert _rate(ExplorationTrigger(0.01), 0.3, 0.3) == pytest.approx(0.7, abs=0.03)
    assert _rate(ExplorationTrigger(0.01), 0.9, 0.9) == pytest.approx(0.1, abs=0.02)


def test_probability_floor_of_the_morse_preset() -> None:
    assert _rate(ExplorationTrigger(0.01, min_prob=0.5), 0.9, 0.9) == pytest.approx(0.5, abs=0.03)
    assert _rate(ExplorationTrigger(0.01, min_prob=0.5), 0.2, 0.2) == pytest.approx(0.8, abs=0.03)


def test_floor_applies_only_below_floor_below() -> None:
    """``jump_floor_below``: below it the morse floor (always jump), at or above it the paper's 1 - P."""
    t = ExplorationTrigger(0.01, min_prob=1.0, floor_below=0.5)
    assert _rate(t, 0.3, 0.3) == 1.0
    assert _rate(t, 0.5, 0.5) == pytest.approx(0.5, abs=0.03)
    assert _rate(t, 0.8, 0.8) == pytest.approx(0.2, abs=0.03)
    assert _rate(t, 1.0, 1.0) == 0.0
    assert _rate(ExplorationTrigger(0.01, min_prob=1.0), 0.8, 0.8) == 1.0  # default: the floor everywhere


def test_the_random_draw_does_not_depend_on_the_probability() -> None:
    """A stalled check draws once whatever its probability, so a run whose checks all have P < floor_below
    keeps the same random stream (and the same jumps) with and without ``jump_floor_below``."""
    a, b = np.random.default_rng(4), np.random.default_rng(4)
    ExplorationTrigger(0.01, min_prob=1.0).should_explore(0.8, 0.8, a)
    ExplorationTrigger(0.01, min_prob=1.0, floor_below=0.5).should_explore(0.8, 0.8, b)
    assert a.random() == b.random()
