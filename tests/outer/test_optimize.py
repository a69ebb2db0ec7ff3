"""``morse.optimize``: determinism, closed-form optimum, the needle test, bad inputs, samplers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morse import optimize
from morse.benchmarks.landscapes import make_landscape
from morse.outer.optimize import METHODS
from morse.outer.samplers import SAMPLERS


@pytest.fixture(autouse=True)
def _shared_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Landscape ranges are cached in this session's temporary folder, not the user's cache."""
    monkeypatch.setenv("MORSE_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "morse-cache"))


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """The RND predictor is a tiny MLP: more threads only contend (and would slow a parallel test run)."""
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(prev)


C = torch.tensor([0.3, -0.2], dtype=torch.float64)


def quadratic(x: torch.Tensor) -> torch.Tensor:
    """Concave, maximum 1 at C; in [0, 1] on [-1, 1]^2 (|x - C|^2 <= 1.3^2 + 1.2^2 < 8)."""
    return 1.0 - ((x - C) ** 2).sum(-1) / 8.0


NEEDLE = torch.tensor([-0.6, -0.6], dtype=torch.float64)
DECOY = torch.tensor([0.6, 0.6], dtype=torch.float64)


def needle(x: torch.Tensor) -> torch.Tensor:
    """A low smooth hill (max ~0.3 at DECOY) that gradient ascent climbs from most starts, and a narrow
    peak of height ~1 at NEEDLE whose basin covers ~15 % of the box."""
    hill = 0.3 * torch.exp(-((x - DECOY) ** 2).sum(-1) / (2 * 0.6**2))
    peak = torch.exp(-((x - NEEDLE) ** 2).sum(-1) / (2 * 0.15**2))
    return ((hill + peak) / 1.01).clamp(0.0, 1.0)


def test_same_seed_same_path_and_different_seeds_differ() -> None:
    f = make_landscape("RandomSpiky", 1)
    a, b = optimize(f, 2, seed=3), optimize(f, 2, seed=3)
    np.testing.assert_array_equal(a.path, b.path)
    assert a.resets == b.resets and a.f_final == b.f_final
    c = optimize(f, 2, seed=4)
    assert not np.array_equal(a.path[:1], c.path[:1])


def test_gradient_ascent_reaches_the_maximum_of_a_concave_quadratic() -> None:
    for seed in range(3):
        res = optimize(quadratic, 2, method="gradient", lr=1.0, seed=seed)
        np.testing.assert_allclose(res.x_final, C.numpy(), atol=1e-3)
        assert res.f_final > 1 - 1e-6
        assert len(res.path) == 100 and res.resets == []


def test_result_fields_are_consistent() -> None:
    f = make_landscape("SmoothPolynomial", 2)
    res = optimize(f, 2, budget=60, seed=0)
    assert res.path.shape == (len(res.values), 2) and len(res.values) <= 60
    assert res.f_best == pytest.approx(res.values.max())
    assert res.f_final == pytest.approx(float(f(torch.as_tensor(res.x_final))))
    assert res.f_final <= res.f_best + 1e-12


def test_morse_finds_the_needle_where_gradient_ascent_fails() -> None:
    seeds = range(20)  # measured at the defaults: morse 12 / 20, gradient 2 / 20
    morse = [optimize(needle, 2, method="morse", seed=s).f_final > 0.9 for s in seeds]
    grad = [optimize(needle, 2, method="gradient", seed=s).f_final > 0.9 for s in seeds]
    assert sum(morse) >= 10, morse
    assert sum(grad) <= 5, grad


@pytest.mark.parametrize("sampler", ["random", "rnd", "cem", "cma", "bo"])
@pytest.mark.parametrize("method", ["periodic", "morse"])
def test_samplers_stay_within_bounds_and_budget(sampler: str, method: str) -> None:
    f = make_landscape("FixedNN", 0)
    lo, hi = -0.5, 0.8
    g = lambda x: f(x / 0.65 - 0.23)  # noqa: E731 - f moved onto the box [lo, hi]
    res = optimize(g, 2, bounds=(lo, hi), budget=47, method=method, sampler=sampler, seed=1)
    assert len(res.path) <= 47
    assert np.all(res.path >= lo) and np.all(res.path <= hi)
    assert lo <= res.x_final.min() and res.x_final.max() <= hi
    if method == "periodic":
        assert res.resets, "periodic exploration jumps every 10 steps"


def _bad(value: float):
    return lambda x: x.sum() * 0 + value


@pytest.mark.parametrize(
    ("f", "match"),
    [
        (_bad(float("nan")), r"f returned nan .* at step 0, x=\["),
        (_bad(float("inf")), r"f returned inf .* at step 0, x=\["),
        (_bad(1.5), r"f returned 1.5 .*\[0, 1\].* at step 0, x=\["),
        (_bad(-0.1), r"f returned -0.1 .* at step 0, x=\["),
    ],
)
def test_bad_values_of_f_raise_naming_step_and_x(f, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        optimize(f, 2)


def test_value_leaving_the_range_later_names_that_step() -> None:
    calls = {"n": 0}

    def f(x: torch.Tensor) -> torch.Tensor:
        calls["n"] += 1
        return x.sum() * 0 + (0.5 if calls["n"] <= 5 else 2.0)

    with pytest.raises(ValueError, match=r"at step 5, x="):
        optimize(f, 2, method="gradient")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"bounds": (1.0, 1.0)}, "lo < hi"),
        ({"bounds": (1.0, -1.0)}, "lo < hi"),
        ({"dim": 0}, "dim must be >= 1"),
        ({"budget": 0}, "budget must be >= 1"),
        ({"method": "adam"}, "unknown method 'adam'; valid choices: " + ", ".join(METHODS)),
        ({"sampler": "grid"}, "unknown sampler 'grid'; valid choices: " + ", ".join(SAMPLERS)),
    ],
)
def test_bad_arguments_raise_with_their_message(kwargs: dict, match: str) -> None:
    args = {"dim": 2, **kwargs}
    with pytest.raises(ValueError, match=match.replace("(", r"\(").replace(")", r"\)")):
        optimize(quadratic, **args)
