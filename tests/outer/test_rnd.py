"""RND novelty (App. A.2) and the softmax candidate choice."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morse.outer.rnd import RNDNovelty, softmax_choice
from morse.outer.samplers import RNDSampler


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """The RND predictor is a tiny MLP: more threads only contend (and would slow a parallel test run)."""
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(prev)


LO, HI = np.full(2, -1.0), np.full(2, 1.0)


def _history(rng: np.random.Generator, n: int = 40) -> np.ndarray:
    return np.clip(rng.normal([-0.6, -0.6], 0.08, size=(n, 2)), -1, 1)


def test_novelty_higher_far_from_history_than_on_it() -> None:
    rng = np.random.default_rng(0)
    hist = _history(rng)
    rnd = RNDNovelty(LO, HI, seed=0)
    rnd.fit(hist)
    far = rng.uniform([0.4, 0.4], [1.0, 1.0], size=(40, 2))
    on, off = rnd.novelty(hist), rnd.novelty(far)
    assert on.shape == (40,) and off.shape == (40,)
    assert off.mean() > 3 * on.mean()
    assert np.median(off) > np.max(on)


def test_fit_stops_at_tolerance_within_iteration_bounds() -> None:
    hist = _history(np.random.default_rng(1), 10)
    rnd = RNDNovelty(LO, HI, tol=1e-3, max_iters=1000, seed=1)
    iters = rnd.fit(hist)
    assert 1 <= iters <= 1000
    assert iters == 1000 or rnd.last_loss < 1e-3
    # Warm start: the second fit on the same data converges at once.
    assert rnd.fit(hist) <= max(2, iters // 10)


def test_novelty_is_invariant_to_the_box_scale() -> None:
    """Inputs are scaled from the bounds to [-1, 1]: the same relative points give the same novelty."""
    hist = _history(np.random.default_rng(2), 20)
    a, b = RNDNovelty(LO, HI, seed=3), RNDNovelty(LO * 50 + 100, HI * 50 + 100, seed=3)
    a.fit(hist)
    b.fit(hist * 50 + 100)
    q = np.random.default_rng(4).uniform(-1, 1, size=(10, 2))
    np.testing.assert_allclose(a.novelty(q), b.novelty(q * 50 + 100), rtol=1e-4, atol=1e-5)


def _top_share(tau: float, n: int = 4000) -> float:
    rng = np.random.default_rng(0)
    scores = np.array([0.0, 0.4, 0.8, 1.0])
    picks = [int(softmax_choice(scores, tau, rng)[0]) for _ in range(n)]
    return float(np.mean(np.array(picks) == 3))


def test_softmax_temperature_concentrates_the_choice() -> None:
    shares = [_top_share(t) for t in (0.0, 1.0, 10.0, 100.0)]
    assert shares[0] == pytest.approx(0.25, abs=0.03)  # tau = 0: uniform
    assert shares == sorted(shares)
    assert shares[2] > 0.8  # tau = 10 (the paper's value)
    assert shares[3] == 1.0


def test_softmax_choice_draws_distinct_indices() -> None:
    idx = softmax_choice(np.array([0.1, 0.2, 0.3, 0.9, 0.5]), 10.0, np.random.default_rng(0), k=4)
    assert len(set(idx.tolist())) == 4


def test_rnd_sampler_prefers_novel_candidates_and_stays_in_bounds() -> None:
    rng = np.random.default_rng(5)
    hist = _history(rng)
    smp = RNDSampler(LO, HI, normalize=True, n_pick=3, seed=0)
    cand = np.concatenate([smp.propose(hist, np.zeros(len(hist)), rng) for _ in range(20)])
    assert cand.shape == (60, 2)
    assert np.all(cand >= -1) and np.all(cand <= 1)
    # Picked points lie far from the visited cluster more often than uniform points would.
    dist = np.linalg.norm(cand - [-0.6, -0.6], axis=1)
    uniform = np.linalg.norm(rng.uniform(-1, 1, size=(4000, 2)) - [-0.6, -0.6], axis=1)
    assert np.median(dist) > np.median(uniform)


def test_diverse_picks_spread_out_instead_of_clustering() -> None:
    def spread(diverse: bool) -> float:
        rng = np.random.default_rng(11)
        hist = _history(rng)
        smp = RNDSampler(LO, HI, normalize=True, n_pick=6, tau=10.0, diverse=diverse, seed=0)
        gaps = []
        for _ in range(10):
            c = smp.propose(hist, np.zeros(len(hist)), rng)
            assert len(c) == 6 and len({tuple(x) for x in c}) == 6  # distinct candidates
            d = np.linalg.norm(c[:, None] - c[None], axis=-1)
            gaps.append(d[np.triu_indices(6, 1)].min())  # closest pair among the picks
        return float(np.mean(gaps))

    assert spread(True) > 2 * spread(False)
