"""The tools a user would pick instead of MORSE's outer loop, at the same budget of evaluations.

Each baseline maximises a black-box ``f: [lo, hi]^d -> [0, 1]`` with ``budget`` evaluations and no gradients,
and returns an :class:`~morse.outer.optimize.OptimizeResult` so the benchmark scores every method alike. All
three answer with the best point they evaluated (that is what a user of these tools would deploy), so for
them ``f_final == f_best``:

* ``random-search`` - ``budget`` uniform points in the box.
* ``pycma`` - CMA-ES from the ``cma`` package (ask/tell, box bounds, default population size
  ``4 + 3 ln d``, initial step ``0.25 (hi - lo)``), started from the same uniform point as
  :func:`morse.optimize` with the same seed.
* ``optuna-tpe`` - Optuna's TPE sampler, one trial per evaluation.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from morse.outer.optimize import OptimizeResult
from morse.utils.optional import require

BASELINES = ("random-search", "pycma", "optuna-tpe")

Objective = Callable[[torch.Tensor], torch.Tensor]


class _Counter:
    """Evaluates ``f`` without gradients and records every point, refusing to exceed the budget."""

    def __init__(self, f: Objective, budget: int) -> None:
        self.f, self.budget = f, int(budget)
        self.path: list[np.ndarray] = []
        self.values: list[float] = []

    @property
    def left(self) -> int:
        return self.budget - len(self.values)

    def __call__(self, x: np.ndarray) -> float:
        if self.left <= 0:
            raise RuntimeError("evaluation budget exhausted")  # a bug in a baseline, not a user error
        x = np.asarray(x, dtype=np.float64).copy()
        with torch.no_grad():
            v = float(self.f(torch.as_tensor(x, dtype=torch.float64)))
        if not np.isfinite(v) or v < 0.0 or v > 1.0:
            raise ValueError(
                f"f returned {v} (must be finite and in [0, 1]) at step {len(self.values)}, x={x.tolist()}"
            )
        self.path.append(x)
        self.values.append(v)
        return v

    def result(self) -> OptimizeResult:
        values = np.asarray(self.values)
        ib = int(np.argmax(values))
        xb = self.path[ib].copy()
        return OptimizeResult(
            x_final=xb,
            f_final=float(values[ib]),
            x_best=xb.copy(),
            f_best=float(values[ib]),
            path=np.asarray(self.path),
            values=values,
            returned_to_best=True,
        )


def _check(dim: int, bounds: tuple[float, float], budget: int) -> tuple[np.ndarray, np.ndarray]:
    if int(dim) < 1:
        raise ValueError(f"dim must be >= 1, got {dim}")
    if not bounds[0] < bounds[1]:
        raise ValueError(f"bounds must satisfy lo < hi, got lo={bounds[0]}, hi={bounds[1]}")
    if int(budget) < 1:
        raise ValueError(f"budget must be >= 1, got {budget}")
    return np.full(dim, float(bounds[0])), np.full(dim, float(bounds[1]))


def random_search(
    f: Objective, dim: int, bounds: tuple[float, float] = (-1.0, 1.0), budget: int = 100, seed: int = 0
) -> OptimizeResult:
    """``budget`` uniform points; the answer is the best."""
    lo, hi = _check(dim, bounds, budget)
    ev = _Counter(f, budget)
    for x in np.random.default_rng(seed).uniform(lo, hi, size=(int(budget), dim)):
        ev(x)
    return ev.result()


def pycma(
    f: Objective, dim: int, bounds: tuple[float, float] = (-1.0, 1.0), budget: int = 100, seed: int = 0
) -> OptimizeResult:
    """CMA-ES (``cma.CMAEvolutionStrategy``) with bounds and the default population; answer = best seen.

    The last generation is cut short when the budget runs out (its partial batch is not told).
    """
    cma = require("cma", "bench", "The 'pycma' baseline")
    lo, hi = _check(dim, bounds, budget)
    x0 = np.random.default_rng(seed).uniform(lo, hi)  # the start point of morse.optimize(seed=seed)
    opts = {"bounds": [list(lo), list(hi)], "seed": int(seed) + 1, "verbose": -9}  # pycma: seed 0 = random
    es = cma.CMAEvolutionStrategy(list(x0), 0.25 * float(bounds[1] - bounds[0]), opts)
    ev = _Counter(f, budget)
    while ev.left > 0:
        xs = es.ask()
        fs = [ev(np.clip(x, lo, hi)) for x in xs[: ev.left]]
        if len(fs) < len(xs):
            break
        es.tell(xs, [-v for v in fs])  # cma minimises
    return ev.result()


def optuna_tpe(
    f: Objective, dim: int, bounds: tuple[float, float] = (-1.0, 1.0), budget: int = 100, seed: int = 0
) -> OptimizeResult:
    """Optuna's ``TPESampler(seed=seed)`` with ``n_trials=budget``; answer = best trial."""
    optuna = require("optuna", "bench", "The 'optuna-tpe' baseline")
    lo, hi = _check(dim, bounds, budget)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    ev = _Counter(f, budget)

    def objective(trial: object) -> float:
        return ev(np.array([trial.suggest_float(f"x{i}", lo[i], hi[i]) for i in range(dim)]))

    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.TPESampler(seed=int(seed)))
    study.optimize(objective, n_trials=int(budget))
    return ev.result()


_FUNCS = {"random-search": random_search, "pycma": pycma, "optuna-tpe": optuna_tpe}


def run_baseline(
    name: str,
    f: Objective,
    dim: int,
    bounds: tuple[float, float] = (-1.0, 1.0),
    budget: int = 100,
    seed: int = 0,
) -> OptimizeResult:
    """Run baseline ``name`` (one of :data:`BASELINES`).

    Raises:
        ValueError: For an unknown name (the message lists the valid ones) or invalid arguments.
    """
    if name not in _FUNCS:
        raise ValueError(f"unknown baseline {name!r}; valid choices: {', '.join(BASELINES)}")
    return _FUNCS[name](f, dim, bounds=bounds, budget=budget, seed=seed)
