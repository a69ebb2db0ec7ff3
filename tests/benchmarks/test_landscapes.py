"""Synthetic landscapes: range, known argmax, determinism, differentiability, any dimension."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morse.benchmarks.landscapes import FAMILIES, GRID_POINTS, make_landscape


@pytest.fixture(autouse=True)
def _shared_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Landscape ranges are cached in this session's temporary folder, not the user's cache."""
    monkeypatch.setenv("MORSE_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "morse-cache"))


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("dim", [1, 2, 5])
def test_values_in_unit_interval_and_max_at_argmax(family: str, dim: int) -> None:
    f = make_landscape(family, seed=0, dim=dim)
    x = torch.rand(2000, dim, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 2 - 1
    with torch.no_grad():
        v = f(x)
        top = float(f(torch.as_tensor(f.argmax)))
    assert v.shape == (2000,)
    assert float(v.min()) >= 0.0 and float(v.max()) <= 1.0
    assert top == pytest.approx(1.0, abs=1e-9)
    assert np.all(np.abs(f.argmax) <= 1.0)


@pytest.mark.parametrize("family", FAMILIES)
def test_grid_max_is_one_and_min_is_zero_in_2d(family: str) -> None:
    f = make_landscape(family, seed=3)
    axis = torch.linspace(-1, 1, GRID_POINTS[2], dtype=torch.float64)
    with torch.no_grad():
        v = f(torch.cartesian_prod(axis, axis))
    # The range comes from local search started at the grid's extremes: the grid reaches it within 1e-3.
    assert float(v.max()) == pytest.approx(1.0, abs=1e-3) and float(v.min()) == pytest.approx(0.0, abs=1e-3)


@pytest.mark.parametrize("family", FAMILIES)
def test_deterministic_per_seed(family: str) -> None:
    x = torch.rand(50, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 2 - 1
    a, b, c = make_landscape(family, 7), make_landscape(family, 7), make_landscape(family, 8)
    with torch.no_grad():
        assert torch.equal(a(x), b(x))
        assert not torch.allclose(a(x), c(x))
    np.testing.assert_array_equal(a.argmax, b.argmax)
    assert a.range == b.range


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("dim", [1, 2, 5])
def test_differentiable_and_matches_finite_differences(family: str, dim: int) -> None:
    f = make_landscape(family, seed=2, dim=dim)
    gen = torch.Generator().manual_seed(3)
    checked = 0
    for _ in range(20):
        x = (torch.rand(dim, generator=gen, dtype=torch.float64) * 1.6 - 0.8).requires_grad_(True)
        y = f(x)
        if not 1e-6 < float(y.detach()) < 1 - 1e-6:
            continue  # clipped region: zero gradient by construction
        (g,) = torch.autograd.grad(y, x)
        assert torch.all(torch.isfinite(g))
        h = 1e-6
        eye = torch.eye(dim, dtype=torch.float64)
        with torch.no_grad():
            fd = torch.stack([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in eye])
        if family == "FixedNN" and not torch.allclose(g, fd, rtol=1e-4, atol=1e-6):
            continue  # a ReLU kink between x - h and x + h
        torch.testing.assert_close(g, fd, rtol=1e-4, atol=1e-6)
        checked += 1
    assert checked >= 10


def test_unknown_family_lists_valid_choices() -> None:
    with pytest.raises(ValueError, match="valid choices: " + ", ".join(FAMILIES)):
        make_landscape("Rastrigin", 0)
