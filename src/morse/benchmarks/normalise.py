"""The range ``[min, max]`` of a synthetic landscape, estimated so that it holds in any dimension.

A landscape is normalised to ``[0, 1]`` by its raw minimum and maximum over the box ``[-1, 1]^d``. The best
of a fixed point set is a good estimate for ``d <= 3`` (a dense grid) but far below the true maximum in
high ``d``: the best of ``2^16`` uniform points in 9-D lies well under what a local ascent from it reaches.
So the range is estimated by **many-start local search** (:func:`estimate_range`):

1. Evaluate a dense point set (:func:`dense_points`): the grid of :data:`GRID_POINTS` for ``d <= 3``, else
   ``2^16`` uniform points from a fixed seed plus the ``2^d`` vertices of the box when ``d <= 13``.
2. From the :data:`N_STARTS` best of them, plus any *hints* the family knows (e.g. the centres of its
   peaks), run projected Adam ascent in the box (:data:`STEPS` steps, step size decaying geometrically
   from 0.05 to 0.0005); likewise descent from the :data:`N_STARTS` worst for the minimum.
3. The maximum is the best value seen anywhere (set or ascent), so it is never below the set's maximum.

Every step is deterministic (fixed seeds, no data-dependent randomness). The result is computed once per
function and cached as a small JSON file under :func:`cache_dir` keyed by family, seed, dimension and
:data:`NORMALISER_VERSION` (written atomically), plus an in-process memo. Each file also stores the raw
function at a few fixed probe points and is ignored when they no longer match, so a changed generating
rule cannot be normalised by a stale range.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from morse.utils.io import atomic_write_json, read_json

#: Bump when the estimate or a family's generating rule changes: old cache files are then ignored.
NORMALISER_VERSION = 1
GRID_POINTS = {1: 2001, 2: 201, 3: 61}
N_UNIFORM = 2**16
MAX_VERTEX_DIM = 13
N_STARTS = 32
STEPS = 300
LR = (0.05, 0.0005)
_CHUNK = 4096
_N_PROBES = 4

Raw = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class Range:
    """Estimated extremes of a raw landscape on the box.

    Attributes:
        lo: Estimated minimum of the raw function.
        hi: Estimated maximum.
        argmin: Where ``lo`` was found, length ``d``.
        argmax: Where ``hi`` was found, length ``d``.
        set_hi: The best value of the dense point set alone (``hi >= set_hi``), for reporting.
    """

    lo: float
    hi: float
    argmin: tuple[float, ...]
    argmax: tuple[float, ...]
    set_hi: float


def dense_points(dim: int) -> torch.Tensor:
    """The fixed point set the search starts from, float64 ``[P, d]``."""
    if dim in GRID_POINTS:
        axis = torch.linspace(-1.0, 1.0, GRID_POINTS[dim], dtype=torch.float64)
        return torch.cartesian_prod(*([axis] * dim)).reshape(-1, dim)
    gen = torch.Generator().manual_seed(12345)
    pts = torch.rand(N_UNIFORM, dim, generator=gen, dtype=torch.float64) * 2 - 1
    if dim <= MAX_VERTEX_DIM:
        corners = torch.cartesian_prod(*([torch.tensor([-1.0, 1.0], dtype=torch.float64)] * dim))
        pts = torch.cat([pts, corners.reshape(-1, dim)])
    return pts


def _evaluate(raw: Raw, pts: torch.Tensor) -> torch.Tensor:
    """``raw`` at ``pts`` ``[P, d]`` in chunks (SmoothPolynomial builds ``[chunk, J, d, 7]``): ``[P]``."""
    with torch.no_grad():
        return torch.cat([raw(chunk) for chunk in pts.split(_CHUNK)])


def local_search(
    raw: Raw, starts: torch.Tensor, sign: float, steps: int = STEPS
) -> tuple[float, torch.Tensor]:
    """Projected Adam on ``sign * raw`` in ``[-1, 1]^d`` from every start at once.

    Args:
        raw: Raw landscape, ``[K, d] -> [K]``.
        starts: Start points, ``[K, d]``.
        sign: ``+1`` to maximise, ``-1`` to minimise.
        steps: Adam steps.

    Returns:
        The best ``sign * raw`` value seen at any iterate (sign included) and its point ``[d]``.
    """
    x = starts.clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=LR[0])
    best_v, best_x = -np.inf, starts[0].clone()
    for t in range(steps + 1):
        v = sign * raw(x)  # [K]
        vd = v.detach()
        i = int(torch.argmax(vd))
        if float(vd[i]) > best_v:
            best_v, best_x = float(vd[i]), x[i].detach().clone()
        if t == steps:
            break
        for group in opt.param_groups:
            group["lr"] = LR[0] * (LR[1] / LR[0]) ** (t / max(steps - 1, 1))
        opt.zero_grad()
        (-v.sum()).backward()
        opt.step()
        with torch.no_grad():
            x.clamp_(-1.0, 1.0)
    return best_v, best_x


def estimate_range(
    raw: Raw, dim: int, hints: torch.Tensor | None = None, n_starts: int = N_STARTS, steps: int = STEPS
) -> Range:
    """Many-start estimate of the raw minimum and maximum over ``[-1, 1]^d`` (see the module docstring).

    Args:
        raw: Raw landscape, float64 ``[..., d] -> [...]``.
        dim: d.
        hints: Extra start points ``[H, d]`` for both searches (clipped into the box).
        n_starts: Best (and worst) points of the dense set the searches start from.
        steps: Adam steps per search.
    """
    pts = dense_points(dim)
    vals = _evaluate(raw, pts)
    extra = torch.zeros(0, dim, dtype=torch.float64) if hints is None else hints.clamp(-1.0, 1.0)
    k = min(n_starts, len(pts))
    i_hi, i_lo = int(vals.argmax()), int(vals.argmin())
    out = []
    for sign, i_set in ((1.0, i_hi), (-1.0, i_lo)):
        top = torch.topk(sign * vals, k).indices
        v, x = local_search(raw, torch.cat([pts[top], extra]), sign, steps)
        v_set = sign * float(vals[i_set])
        out.append((v, x) if v > v_set else (v_set, pts[i_set]))
    (hi, x_hi), (neg_lo, x_lo) = out
    return Range(
        lo=-neg_lo,
        hi=hi,
        argmin=tuple(float(c) for c in x_lo),
        argmax=tuple(float(c) for c in x_hi),
        set_hi=float(vals[i_hi]),
    )


def cache_dir() -> Path:
    """Where ranges are cached: ``$MORSE_CACHE_DIR/landscapes``, else ``$XDG_CACHE_HOME/morse-rl/landscapes``
    (default ``~/.cache/morse-rl/landscapes``)."""
    if os.environ.get("MORSE_CACHE_DIR"):
        return Path(os.environ["MORSE_CACHE_DIR"]) / "landscapes"
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "morse-rl" / "landscapes"


def _probes(raw: Raw, dim: int) -> list[float]:
    gen = torch.Generator().manual_seed(2024)
    pts = torch.rand(_N_PROBES, dim, generator=gen, dtype=torch.float64) * 2 - 1
    return [float(v) for v in _evaluate(raw, pts)]


_MEMO: dict[Path, Range] = {}


def cached_range(name: str, seed: int, dim: int, raw: Raw, hints: torch.Tensor | None = None) -> Range:
    """:func:`estimate_range` of instance ``seed`` of family ``name``, computed once and cached.

    The cache file is ``<cache_dir()>/<name>-seed<seed>-d<dim>-v<NORMALISER_VERSION>.json``; a file whose
    probe values differ from ``raw``'s (beyond 1e-12 relative) or that cannot be read is recomputed.
    """
    path = cache_dir() / f"{name}-seed{seed}-d{dim}-v{NORMALISER_VERSION}.json"
    if path in _MEMO:
        return _MEMO[path]
    probes = _probes(raw, dim)
    rng: Range | None = None
    if path.is_file():
        try:
            data = read_json(path)
            if np.allclose(data["probes"], probes, rtol=1e-12, atol=0.0):
                rng = Range(
                    lo=float(data["lo"]),
                    hi=float(data["hi"]),
                    argmin=tuple(data["argmin"]),
                    argmax=tuple(data["argmax"]),
                    set_hi=float(data["set_hi"]),
                )
        except (ValueError, KeyError, TypeError):
            rng = None
    if rng is None:
        rng = estimate_range(raw, dim, hints)
        record = {
            "family": name,
            "seed": seed,
            "dim": dim,
            "version": NORMALISER_VERSION,
            "lo": rng.lo,
            "hi": rng.hi,
            "argmin": list(rng.argmin),
            "argmax": list(rng.argmax),
            "set_hi": rng.set_hi,
            "probes": probes,
        }
        atomic_write_json(path, record)
    _MEMO[path] = rng
    return rng
