"""The explorer's decisions at its edges (the presets are exercised through optimize and the trainer)."""

from __future__ import annotations

import numpy as np
import pytest

from morse.outer.explorer import Explorer, ExplorerConfig
from morse.outer.samplers import make_sampler


@pytest.mark.parametrize("sampler", ["random", "rnd"])
def test_a_jump_before_any_record_proposes_points_in_the_box(sampler: str) -> None:
    lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    ex = Explorer(
        make_sampler(sampler, lo, hi, seed=0), ExplorerConfig.preset("paper", 10), np.random.default_rng(0)
    )
    d = ex.check(perf=0.0, steps_left=100)  # no improvement from "nothing", P = 0: jump with probability 1
    assert d.action == "jump" and d.candidates.shape[1] == 3
    assert np.all(d.candidates >= lo) and np.all(d.candidates <= hi)


def test_morse_returns_to_the_best_point_when_too_little_budget_is_left() -> None:
    lo, hi = np.zeros(2), np.ones(2)
    ex = Explorer(
        make_sampler("random", lo, hi, seed=0), ExplorerConfig.preset("morse", 10), np.random.default_rng(0)
    )
    ex.record(np.array([0.2, 0.2]), 0.9, payload="ckpt")
    ex.check(0.9, steps_left=100)
    ex.record(np.array([0.8, 0.8]), 0.1)
    d = ex.check(0.1, steps_left=5)  # a jump is due (no improvement) but 5 < reserve = 10 steps remain
    assert d.action == "return" and ex.best.payload == "ckpt"
    x, f, returned = ex.final(np.array([0.8, 0.8]), 0.1)
    assert returned and f == 0.9 and np.allclose(x, [0.2, 0.2])
