"""``morse.optimize``: the outer loop alone, on a differentiable function of the weights (paper Sec. 5.1).

This is MORSE with the inner RL loop replaced by a known performance function ``f: [lo, hi]^d -> [0, 1]``:
projected gradient ascent on ``f`` (one evaluation of ``f`` and its gradient per step) plus the exploration
policy of :mod:`morse.outer.explorer`. Every evaluation of ``f`` counts against ``budget``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from morse.outer.explorer import Decision, Explorer, ExplorerConfig
from morse.outer.samplers import SAMPLERS, make_sampler

METHODS = ("gradient", "periodic", "morse-paper", "morse")
STEPS = ("clip", "adam")
#: Ascent step per method: ``morse`` takes the per-coordinate ``adam`` step, the others the paper's ``clip``.
#: Tuned on landscape seeds 100..109 at d = 9 (morse average 0.465 -> 0.677; adding 4 trust-region probes
#: around the best point, ``n_local = 4``, did not help: 0.464 clip, 0.643 adam) and checked on the
#: benchmark's seeds 0..9: d = 9 (2 runs each) 0.494 -> 0.670, d = 2 (3 runs each) 0.946 -> 0.964.
DEFAULT_STEP = {"gradient": "clip", "periodic": "clip", "morse-paper": "clip", "morse": "adam"}
_PRESET = {"gradient": "none", "periodic": "periodic", "morse-paper": "paper", "morse": "morse"}

#: Defaults of our ``morse`` method for the RND sampler; one set for every landscape family: ``n_pick = 8``
#: novel candidates are evaluated per jump and the best is taken. They are picked one at a time by
#: ``softmax(tau * novelty)`` (novelty rescaled to [0, 1] over the candidates, tau = 10 as in App. A.2),
#: each pick damping the scores near it (``diverse``), so the probes cover several novel regions instead of
#: clustering in the most novel one. Tuned on landscape seeds 100..109, never the benchmark's 0..9
#: (``scripts/tune_synthetic.py``; average over the 3 families). Without ``diverse``: tau 10 with
#: 2 / 3 / 5 / 6 / 8 / 10 probes 0.924 / 0.943 / 0.950 / 0.952 / 0.956 / 0.956; tau 5 with 5 / 8 / 10
#: probes 0.949 / 0.962 / 0.958; a nearby-performance term (perf_weight 0.5 / 1.0) lowered it to
#: 0.943 / 0.932. With ``diverse``: 5 probes tau 10 0.960, 8 probes tau 10 0.964, tau 5 0.960,
#: tau 5 with bandwidth 0.5 0.964.
MORSE_RND_DEFAULTS: dict[str, Any] = {"normalize": True, "n_pick": 8, "diverse": True, "perf_weight": 0.0}


@dataclass
class OptimizeResult:
    """What :func:`optimize` returns.

    Attributes:
        x_final: The answer: final iterate (for ``morse``, the best point if it beats it), shape ``[d]``.
        f_final: ``f(x_final)``.
        x_best: Best point evaluated, shape ``[d]``.
        f_best: Its value.
        path: Every evaluated point in order, shape ``[E, d]``, ``E <= budget``.
        values: ``f`` at each, shape ``[E]``.
        resets: Indices into ``path`` where a jump landed.
        returns: Indices into ``path`` after which the search went back to the best point (``morse``).
        probes: Indices into ``path`` evaluated as jump candidates (batch samplers, ``n_pick > 1``); the
            chosen one is also in ``resets``.
        returned_to_best: Whether the answer is the remembered best point rather than the last iterate.
    """

    x_final: np.ndarray
    f_final: float
    x_best: np.ndarray
    f_best: float
    path: np.ndarray
    values: np.ndarray
    resets: list[int] = field(default_factory=list)
    returns: list[int] = field(default_factory=list)
    returned_to_best: bool = False
    probes: list[int] = field(default_factory=list)


class _Step:
    """The ascent step: ``clip`` (the paper's: ``lr * g`` with ``|g|`` clipped to ``max_grad_norm``) or
    ``adam`` (per-coordinate normalised: Adam's moment ratio, so each weight moves up to ~``lr`` per step
    whatever d and the gradient's scale; the moments restart after every jump or return)."""

    def __init__(self, kind: str, lr: float, max_grad_norm: float, dim: int) -> None:
        self.kind, self.lr, self.max_grad_norm = kind, lr, max_grad_norm
        self.m, self.v, self.t = np.zeros(dim), np.zeros(dim), 0

    def reset(self) -> None:
        self.m[:], self.v[:], self.t = 0.0, 0.0, 0

    def __call__(self, g: np.ndarray) -> np.ndarray:
        """The move ``[d]`` for gradient ``g`` ``[d]``."""
        if self.kind == "clip":
            norm = float(np.linalg.norm(g))
            return self.lr * g * (min(1.0, self.max_grad_norm / norm) if norm > 0 else 0.0)
        b1, b2 = 0.9, 0.999
        self.t += 1
        self.m = b1 * self.m + (1 - b1) * g
        self.v = b2 * self.v + (1 - b2) * g**2
        m_hat, v_hat = self.m / (1 - b1**self.t), self.v / (1 - b2**self.t)
        return self.lr * m_hat / (np.sqrt(v_hat) + 1e-12)


def _check_args(dim: int, bounds: tuple[float, float], budget: int, method: str, sampler: str) -> None:
    if int(dim) < 1:
        raise ValueError(f"dim must be >= 1, got {dim}")
    lo, hi = bounds
    if not lo < hi:
        raise ValueError(f"bounds must satisfy lo < hi, got lo={lo}, hi={hi}")
    if int(budget) < 1:
        raise ValueError(f"budget must be >= 1, got {budget}")
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; valid choices: {', '.join(METHODS)}")
    if sampler not in SAMPLERS:
        raise ValueError(f"unknown sampler {sampler!r}; valid choices: {', '.join(SAMPLERS)}")


class _Objective:
    """Evaluates ``f`` and its gradient, validates the value, counts evaluations."""

    def __init__(self, f: Callable[[torch.Tensor], torch.Tensor], budget: int) -> None:
        self.f, self.budget, self.used = f, budget, 0

    @property
    def left(self) -> int:
        return self.budget - self.used

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        step = self.used
        self.used += 1
        xt = torch.tensor(x, dtype=torch.float64, requires_grad=True)
        y = self.f(xt)
        if not isinstance(y, torch.Tensor):
            y = torch.as_tensor(y, dtype=torch.float64)
        if y.numel() != 1:
            raise ValueError(
                f"f must return a scalar; got shape {tuple(y.shape)} at step {step}, x={x.tolist()}"
            )
        v = float(y.detach())
        if not np.isfinite(v) or v < 0.0 or v > 1.0:
            raise ValueError(f"f returned {v} (must be finite and in [0, 1]) at step {step}, x={x.tolist()}")
        if y.requires_grad:
            (g,) = torch.autograd.grad(y.reshape(()), xt, allow_unused=True)
            g = np.zeros_like(x) if g is None else g.numpy()
        else:
            g = np.zeros_like(x)
        if not np.all(np.isfinite(g)):
            raise ValueError(f"gradient of f is not finite at step {step}, x={x.tolist()}")
        return v, g


def optimize(
    f: Callable[[torch.Tensor], torch.Tensor],
    dim: int,
    bounds: tuple[float, float] = (-1.0, 1.0),
    budget: int = 100,
    method: str = "morse",
    sampler: str = "rnd",
    lr: float = 0.05,
    explore_every: int = 10,
    seed: int = 0,
    x0: np.ndarray | None = None,
    alpha: float = 0.01,
    max_grad_norm: float = 1.0,
    sampler_kwargs: dict[str, Any] | None = None,
    step: str | None = None,
) -> OptimizeResult:
    """Maximise ``f`` over the box with MORSE's outer loop.

    Args:
        f: Differentiable performance function: a float64 tensor ``[d]`` to a scalar tensor in ``[0, 1]``.
        dim: d, the number of weights.
        bounds: ``(lo, hi)`` of every coordinate.
        budget: Evaluations of ``f`` allowed (a gradient step is one; a probed candidate is one).
        method: ``gradient`` (No Exploration), ``periodic`` (jump every ``explore_every`` steps),
            ``morse-paper`` (Alg. 1 exactly) or ``morse`` (our default; see :mod:`morse.outer.explorer`).
        sampler: ``random``, ``rnd``, ``cem``, ``cma`` or ``bo``.
        lr: Step size of projected gradient ascent (after clipping the gradient norm to ``max_grad_norm``).
        explore_every: Gradient steps between exploration checks.
        seed: Seeds the start point, the trigger and the sampler: the same seed gives the same path.
        x0: Start point ``[d]``; uniform in the box by default.
        alpha: Improvement threshold of the trigger.
        max_grad_norm: Gradient-norm clip.
        sampler_kwargs: Passed to the sampler (for ``morse`` + ``rnd`` they update
            :data:`MORSE_RND_DEFAULTS`).
        step: ``clip`` (the paper's) or ``adam`` (per-coordinate normalised; see :class:`_Step`); default
            :data:`DEFAULT_STEP` of the method.

    Returns:
        An :class:`OptimizeResult`.

    Raises:
        ValueError: On invalid arguments, or when ``f`` returns NaN/inf or a value outside ``[0, 1]`` (the
            message names the step and ``x``).
    """
    _check_args(dim, bounds, budget, method, sampler)
    step = DEFAULT_STEP[method] if step is None else step
    if step not in STEPS:
        raise ValueError(f"unknown step {step!r}; valid choices: {', '.join(STEPS)}")
    ascent = _Step(step, lr, max_grad_norm, dim)
    lo, hi = np.full(dim, float(bounds[0])), np.full(dim, float(bounds[1]))
    rng = np.random.default_rng(seed)
    kwargs = dict(MORSE_RND_DEFAULTS) if (method == "morse" and sampler == "rnd") else {}
    kwargs.update(sampler_kwargs or {})
    smp = make_sampler(sampler, lo, hi, seed=seed, **kwargs)
    explorer = Explorer(smp, ExplorerConfig.preset(_PRESET[method], explore_every, alpha), rng)
    obj = _Objective(f, int(budget))

    x = rng.uniform(lo, hi) if x0 is None else np.clip(np.asarray(x0, dtype=np.float64), lo, hi)
    path: list[np.ndarray] = []
    values: list[float] = []
    resets: list[int] = []
    returns: list[int] = []
    probes: list[int] = []
    cached: tuple[float, np.ndarray] | None = None
    since_reset = 0

    def record(xv: np.ndarray, fv: float, gv: np.ndarray) -> None:
        path.append(xv.copy())
        values.append(fv)
        explorer.record(xv, fv, payload=gv)

    while obj.left > 0 or cached is not None:
        if cached is None:
            fx, gx = obj(x)
            record(x, fx, gx)
        else:
            fx, gx = cached
            cached = None
        since_reset += 1
        if obj.left <= 0:
            break
        if since_reset % explore_every == 0:
            decision: Decision = explorer.check(fx, obj.left)
            if decision.action == "return":
                x, cached = explorer.best.x.copy(), (explorer.best.f, explorer.best.payload)
                ascent.reset()
                returns.append(len(path) - 1)
                since_reset = 0
                continue
            if decision.action == "jump":
                ascent.reset()
                cand = decision.candidates
                if smp.needs_evaluation or len(cand) > 1:
                    evals = []
                    for c in cand[: obj.left]:
                        evals.append(obj(c))
                        record(c, *evals[-1])
                    i = explorer.commit(cand[: len(evals)], np.array([e[0] for e in evals]))
                    probes.extend(range(len(path) - len(evals), len(path)))
                    x, cached = cand[i].copy(), evals[i]
                    resets.append(len(path) - len(evals) + i)
                else:
                    x = cand[0].copy()
                    resets.append(len(path))
                since_reset = 0
                continue
        x = np.clip(x + ascent(gx), lo, hi)

    x_last, f_last = path[-1], values[-1]
    x_fin, f_fin, returned = explorer.final(x_last, f_last)
    ib = int(np.argmax(values))
    return OptimizeResult(
        x_final=np.asarray(x_fin),
        f_final=float(f_fin),
        x_best=path[ib].copy(),
        f_best=float(values[ib]),
        path=np.asarray(path),
        values=np.asarray(values),
        resets=resets,
        returns=returns,
        returned_to_best=returned,
        probes=probes,
    )
