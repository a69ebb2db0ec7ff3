"""``morse.optimize`` options for many weights: the per-coordinate step and trust-region probes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morse import optimize
from morse.outer.optimize import DEFAULT_STEP, STEPS
from morse.outer.samplers import RNDSampler


@pytest.fixture(autouse=True)
def _one_torch_thread():
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(prev)


C9 = torch.linspace(-0.6, 0.5, 9, dtype=torch.float64)


def quadratic9(x: torch.Tensor) -> torch.Tensor:
    """Concave on [-1, 1]^9, maximum 1 at C9; in [0, 1] (|x - C9|^2 <= 9 * 1.6^2 < 24)."""
    return 1.0 - ((x - C9) ** 2).sum(-1) / 24.0


def test_adam_step_climbs_a_9d_quadratic_faster_than_the_clipped_step() -> None:
    clip = optimize(quadratic9, 9, method="gradient", budget=40, seed=0)
    adam = optimize(quadratic9, 9, method="gradient", budget=40, seed=0, step="adam")
    np.testing.assert_array_equal(clip.path[0], adam.path[0])  # same start
    assert adam.f_final > clip.f_final
    long = optimize(quadratic9, 9, method="gradient", budget=300, seed=0, step="adam", lr=0.02)
    assert long.f_final > 1 - 1e-3


def test_adam_step_moves_each_coordinate_by_about_lr_on_the_first_step() -> None:
    res = optimize(quadratic9, 9, method="gradient", budget=2, seed=1, step="adam", lr=0.05)
    move = np.abs(res.path[1] - res.path[0])
    np.testing.assert_allclose(move[move > 0], 0.05, rtol=1e-6)


def test_default_steps_paper_clipped_ours_adam_and_bad_steps_raise() -> None:
    for method, step in DEFAULT_STEP.items():
        a = optimize(quadratic9, 9, method=method, seed=2, budget=30)
        b = optimize(quadratic9, 9, method=method, seed=2, budget=30, step=step)
        np.testing.assert_array_equal(a.path, b.path)
    assert DEFAULT_STEP["morse-paper"] == "clip" and DEFAULT_STEP["morse"] == "adam"
    with pytest.raises(ValueError, match="unknown step 'sgd'; valid choices: " + ", ".join(STEPS)):
        optimize(quadratic9, 9, step="sgd")


def test_local_probes_lie_around_the_best_point_and_the_rest_are_novel() -> None:
    lo, hi = np.full(9, -1.0), np.full(9, 1.0)
    rng = np.random.default_rng(0)
    hx = rng.uniform(lo, hi, size=(30, 9))
    hf = rng.uniform(size=30)
    smp = RNDSampler(lo, hi, n_pick=8, n_local=3, local_radius=0.05, diverse=True, normalize=True, seed=0)
    cand = smp.propose(hx, hf, np.random.default_rng(1))
    assert cand.shape == (8, 9) and np.all(np.abs(cand) <= 1.0)
    best = hx[int(np.argmax(hf))]
    near = np.linalg.norm(cand - best, axis=1) < 0.05 * 6  # 6 sigma in 9-D
    assert near[-3:].all() and not near[:5].any()


def test_n_local_zero_is_the_old_sampler_and_too_many_local_probes_raise() -> None:
    f = optimize(quadratic9, 9, seed=3, budget=40)
    g = optimize(quadratic9, 9, seed=3, budget=40, sampler_kwargs={"n_local": 0})
    np.testing.assert_array_equal(f.path, g.path)
    with pytest.raises(ValueError, match="n_local must be in"):
        RNDSampler(np.zeros(2) - 1, np.ones(2), n_pick=2, n_local=3)
