"""The landscapes' range estimate: beats the uniform set, finds closed-form extremes, caches."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from morse.benchmarks import normalise
from morse.benchmarks.landscapes import FAMILIES, make_landscape
from morse.benchmarks.normalise import cached_range, dense_points, estimate_range


@pytest.fixture(autouse=True)
def _private_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Each test gets an empty cache (and the in-process memo forgets the others')."""
    monkeypatch.setenv("MORSE_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(normalise, "_MEMO", {})
    return tmp_path / "cache" / "landscapes"


C9 = torch.linspace(-0.7, 0.6, 9, dtype=torch.float64)


def bump(x: torch.Tensor) -> torch.Tensor:
    """One Gaussian bump of height 1 at C9 (width 0.4): in 9-D uniform points come nowhere near 1."""
    return torch.exp(-0.5 * ((x - C9) ** 2).sum(-1) / 0.4**2)


def quadratic(x: torch.Tensor) -> torch.Tensor:
    """Concave, maximum 0 at C9; minimum at the vertex farthest from C9."""
    return -((x - C9) ** 2).sum(-1)


def test_local_search_beats_the_uniform_set_and_finds_a_closed_form_maximum() -> None:
    r = estimate_range(bump, 9)
    with torch.no_grad():
        uniform_max = float(bump(dense_points(9)).max())
    assert uniform_max < 0.5  # the old normaliser's maximum: far below the true 1
    assert r.hi >= r.set_hi >= uniform_max
    assert r.hi == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(r.argmax, C9.numpy(), atol=1e-3)


def test_closed_form_minimum_and_maximum_of_a_quadratic() -> None:
    r = estimate_range(quadratic, 9)
    far = torch.where(C9 > 0, -1.0, 1.0).to(torch.float64)  # the farthest vertex
    assert r.hi == pytest.approx(0.0, abs=1e-6)
    assert r.lo == pytest.approx(float(quadratic(far)), rel=1e-9)
    np.testing.assert_allclose(r.argmin, far.numpy())


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("dim", [2, 9])
def test_values_stay_in_unit_interval_without_clipping(family: str, dim: int) -> None:
    """Unclamped values at uniform points and along gradient ascent from the best of them stay in [0, 1]."""
    f = make_landscape(family, seed=5, dim=dim)
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(20000, dim, generator=gen, dtype=torch.float64) * 2 - 1
    with torch.no_grad():
        v = f.unclipped(x)
    assert float(v.min()) >= -1e-9 and float(v.max()) <= 1 + 1e-9
    # Ascent with another optimiser (plain normalised gradient steps) from 16 other starts.
    z = x[torch.topk(v, 16).indices].clone().requires_grad_(True)
    top = -np.inf
    for _ in range(400):
        y = f.unclipped(z)
        top = max(top, float(y.detach().max()))
        (g,) = torch.autograd.grad(y.sum(), z)
        with torch.no_grad():
            z += 0.01 * g / g.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            z.clamp_(-1.0, 1.0)
    assert top <= 1 + 1e-6
    with torch.no_grad():
        assert float(f.unclipped(torch.as_tensor(f.argmax))) == pytest.approx(1.0, abs=1e-9)
        assert float(f.unclipped(torch.as_tensor(f.argmin))) == pytest.approx(0.0, abs=1e-9)


def test_random_spiky_in_9d_is_normalised_by_its_tallest_peak() -> None:
    """The spike of height 1 (plus a low base) is the maximum; uniform points alone miss it by far."""
    f = make_landscape("RandomSpiky", seed=0, dim=9)
    assert 1.0 <= f.range.hi <= 1.2 + 1e-9
    assert f.range.set_hi < 0.5 * f.range.hi


def test_cache_returns_identical_values(_private_cache: Path) -> None:
    a = make_landscape("SmoothPolynomial", seed=1, dim=4)
    files = list(_private_cache.glob("*.json"))
    assert [p.name for p in files] == [f"SmoothPolynomial-seed1-d4-v{normalise.NORMALISER_VERSION}.json"]
    normalise._MEMO.clear()  # force a read of the file
    b = make_landscape("SmoothPolynomial", seed=1, dim=4)
    assert b.range == a.range
    x = torch.rand(100, 4, generator=torch.Generator().manual_seed(2), dtype=torch.float64) * 2 - 1
    with torch.no_grad():
        assert torch.equal(a(x), b(x))


def test_cache_file_is_used_and_a_stale_one_is_recomputed(_private_cache: Path) -> None:
    r = cached_range("Quad", 0, 9, quadratic)
    path = _private_cache / f"Quad-seed0-d9-v{normalise.NORMALISER_VERSION}.json"
    data = json.loads(path.read_text())
    data["hi"] = 123.0  # a tampered value with matching probes is what the cache returns
    path.write_text(json.dumps(data))
    normalise._MEMO.clear()
    assert cached_range("Quad", 0, 9, quadratic).hi == 123.0
    normalise._MEMO.clear()
    # Another function under the same key (a changed generating rule): the probes differ, so recomputed.
    other = cached_range("Quad", 0, 9, bump)
    assert other.hi == pytest.approx(1.0, abs=1e-6) and other != r
