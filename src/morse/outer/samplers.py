"""Where to jump when the outer loop explores: one interface, five samplers (paper Sec. 5.1.2, App. A.3).

A sampler proposes candidate weight vectors inside the box ``[lo, hi]``. Sequential samplers (``random``,
``rnd``, ``bo``) propose one point and the optimiser moves there without evaluating it; batch samplers
(``cem``, ``cma``) propose a batch of 5 that must be evaluated (each evaluation costs one unit of budget),
are told the results, keep the top 40 % (2 elites) to guide the next batch, and the best of the batch
becomes the new starting point.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from morse.outer.rnd import RNDNovelty, softmax_choice
from morse.utils.optional import require

SAMPLERS = ("random", "rnd", "cem", "cma", "bo")


class Sampler(ABC):
    """Proposes candidate weight vectors.

    Attributes:
        needs_evaluation: If True, the caller must evaluate every proposed candidate, call :meth:`tell`, and
            jump to the best one; if False, the single proposal is the jump target.
    """

    needs_evaluation: bool = False

    def __init__(self, lo: np.ndarray, hi: np.ndarray) -> None:
        self.lo = np.asarray(lo, dtype=np.float64)
        self.hi = np.asarray(hi, dtype=np.float64)
        self.dim = self.lo.shape[0]

    def uniform(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` uniform points in the box, shape ``[n, d]``."""
        return rng.uniform(self.lo, self.hi, size=(n, self.dim))

    @abstractmethod
    def propose(self, history_x: np.ndarray, history_f: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Propose candidates.

        Args:
            history_x: Visited points, shape ``[M, d]``.
            history_f: Their performance in ``[0, 1]``, shape ``[M]``.
            rng: Random generator (all randomness goes through it or a seeded member).

        Returns:
            Candidates, shape ``[m, d]``.
        """

    def tell(self, xs: np.ndarray, fs: np.ndarray) -> None:  # noqa: B027 - optional hook
        """Receive the evaluations of proposed candidates (batch samplers only)."""

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:  # noqa: B027 - optional hook
        pass


class RandomSampler(Sampler):
    """A uniform point in the box (the paper's ``random``; the RL ablation ``wo/ Novelty Metric``)."""

    def propose(self, history_x: np.ndarray, history_f: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return self.uniform(1, rng)


class RNDSampler(Sampler):
    """RND-novelty candidate selection (paper Alg. 1 lines 2-6).

    Draws ``n_candidates`` uniform points, trains the RND predictor on the visited history, and picks
    ``n_pick`` of them with probabilities ``softmax(tau * score)``.

    With the paper's settings (``normalize=False``, ``perf_weight=0``, ``n_pick=1``) the score is the raw
    novelty. Our default outer loop rescales novelty to ``[0, 1]`` over the candidates (so that ``tau`` does
    not depend on the networks' output scale) and may add ``perf_weight`` times a kernel estimate of the
    performance observed near each candidate: an upper-confidence-style score over novelty and nearby
    performance (the paper's future work, Sec. 6). With ``n_pick > 1`` the candidates must be evaluated.

    Args:
        lo: Lower bounds ``[d]``.
        hi: Upper bounds ``[d]``.
        n_candidates: N, the uniform candidates scored per exploration.
        tau: Softmax inverse temperature (App. A.2: 10).
        normalize: Rescale scores to ``[0, 1]`` before the softmax.
        perf_weight: Weight of the nearby-performance estimate in the score.
        bandwidth: Kernel bandwidth of that estimate, in units of the box scaled to ``[-1, 1]``.
        n_pick: Candidates returned per proposal.
        diverse: Pick the ``n_pick`` one at a time, each time damping the scores of the candidates near
            the ones already picked by ``1 - exp(-d^2 / (2 bandwidth^2))`` (d in the box scaled to
            ``[-1, 1]``), as if the picked ones had been visited; without it the picks cluster in the
            single most novel region.
        n_local: Of the ``n_pick`` candidates, this many are instead drawn around the best visited point
            (a trust region: Gaussian with std ``local_radius`` per coordinate in the box scaled to
            ``[-1, 1]``, clipped into the box); 0 = novelty only.
        local_radius: That std.
        seed: Seeds the RND networks.
        rnd_kwargs: Passed to :class:`~morse.outer.rnd.RNDNovelty`.
    """

    def __init__(
        self,
        lo: np.ndarray,
        hi: np.ndarray,
        n_candidates: int = 100,
        tau: float = 10.0,
        normalize: bool = False,
        perf_weight: float = 0.0,
        bandwidth: float = 0.25,
        n_pick: int = 1,
        diverse: bool = False,
        n_local: int = 0,
        local_radius: float = 0.1,
        seed: int = 0,
        **rnd_kwargs: Any,
    ) -> None:
        super().__init__(lo, hi)
        self.rnd = RNDNovelty(self.lo, self.hi, seed=seed, **rnd_kwargs)
        self.n_candidates, self.tau, self.normalize = n_candidates, tau, normalize
        self.perf_weight, self.bandwidth, self.n_pick = perf_weight, bandwidth, n_pick
        self.diverse = diverse
        if not 0 <= n_local <= n_pick:
            raise ValueError(f"n_local must be in [0, n_pick={n_pick}], got {n_local}")
        self.n_local, self.local_radius = n_local, local_radius
        self.needs_evaluation = n_pick > 1

    def scores(self, cand: np.ndarray, history_x: np.ndarray, history_f: np.ndarray) -> np.ndarray:
        """Selection score of each candidate, shape ``[N]`` (call after the predictor is fitted)."""
        s = self.rnd.novelty(cand)
        if self.normalize:
            s = (s - s.min()) / max(s.max() - s.min(), 1e-12)
        if self.perf_weight > 0 and len(history_f):
            scale = 2.0 / (self.hi - self.lo)
            d2 = (((cand[:, None, :] - history_x[None, :, :]) * scale) ** 2).sum(-1)  # [N, M]
            k = np.exp(-0.5 * d2 / self.bandwidth**2)
            # Nadaraya-Watson estimate, shrunk towards 0 where no history is near.
            near = (k * history_f[None, :]).sum(1) / (k.sum(1) + 1.0)
            s = s + self.perf_weight * near
        return s

    def _local(self, history_x: np.ndarray, history_f: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``n_local`` points around the best visited one, ``[n_local, d]``."""
        best = history_x[int(np.argmax(history_f))]
        half = (self.hi - self.lo) / 2
        step = rng.normal(0.0, self.local_radius, size=(self.n_local, self.dim)) * half
        return np.clip(best + step, self.lo, self.hi)

    def propose(self, history_x: np.ndarray, history_f: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if not (self.n_local and len(history_x)):
            return self._novel(history_x, history_f, rng, self.n_pick)
        local = self._local(history_x, history_f, rng)
        n_novel = self.n_pick - self.n_local
        return np.concatenate([self._novel(history_x, history_f, rng, n_novel), local]) if n_novel else local

    def _novel(
        self, history_x: np.ndarray, history_f: np.ndarray, rng: np.random.Generator, n: int
    ) -> np.ndarray:
        """``n`` novel candidates (Alg. 1 lines 2-6, with ``diverse`` picks), ``[n, d]``."""
        cand = self.uniform(self.n_candidates, rng)
        if len(history_x):
            self.rnd.fit(history_x)
        scores = self.scores(cand, history_x, history_f)
        if not self.diverse or n == 1:
            return cand[softmax_choice(scores, self.tau, rng, n)]
        scaled = cand * (2.0 / (self.hi - self.lo))
        picked: list[int] = []
        for _ in range(min(n, len(cand))):
            z = scores.copy()
            z[picked] = -np.inf
            i = int(softmax_choice(z, self.tau, rng, 1)[0])
            picked.append(i)
            d2 = ((scaled - scaled[i]) ** 2).sum(-1)
            scores = scores * (1.0 - np.exp(-0.5 * d2 / self.bandwidth**2))
        return cand[picked]

    def state_dict(self) -> dict[str, Any]:
        return {"rnd": self.rnd.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rnd.load_state_dict(state["rnd"])


class CEMSampler(Sampler):
    """Cross-entropy method: Gaussian batches of 5, refitted to the top 2 (paper Sec. 5.1.2)."""

    needs_evaluation = True

    def __init__(
        self, lo: np.ndarray, hi: np.ndarray, batch: int = 5, n_elite: int = 2, min_std: float = 0.05
    ) -> None:
        super().__init__(lo, hi)
        self.batch, self.n_elite = batch, n_elite
        self.mean = (self.lo + self.hi) / 2
        self.std = (self.hi - self.lo) / 2
        self.min_std = min_std * (self.hi - self.lo)

    def propose(self, history_x: np.ndarray, history_f: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return np.clip(rng.normal(self.mean, self.std, size=(self.batch, self.dim)), self.lo, self.hi)

    def tell(self, xs: np.ndarray, fs: np.ndarray) -> None:
        elite = xs[np.argsort(-fs)[: self.n_elite]]
        self.mean = elite.mean(0)
        self.std = np.maximum(elite.std(0), self.min_std)

    def state_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.copy(), "std": self.std.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.mean, self.std = np.asarray(state["mean"]), np.asarray(state["std"])


class CMASampler(Sampler):
    """CMA-ES from ``pycma`` with population 5 and 2 parents (paper Sec. 5.1.2)."""

    needs_evaluation = True

    def __init__(self, lo: np.ndarray, hi: np.ndarray, batch: int = 5, n_elite: int = 2, seed: int = 0):
        super().__init__(lo, hi)
        cma = require("cma", "bench", "The 'cma' sampler")
        opts = {
            "popsize": batch,
            "CMA_mu": n_elite,
            "bounds": [list(self.lo), list(self.hi)],
            "seed": int(seed) + 1,  # pycma treats seed 0 as "random"
            "verbose": -9,
        }
        sigma0 = 0.3 * float(np.mean(self.hi - self.lo))
        self.es = cma.CMAEvolutionStrategy(list((self.lo + self.hi) / 2), sigma0, opts)
        self._asked: list[np.ndarray] = []

    def propose(self, history_x: np.ndarray, history_f: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        self._asked = self.es.ask()
        return np.clip(np.asarray(self._asked), self.lo, self.hi)

    def tell(self, xs: np.ndarray, fs: np.ndarray) -> None:
        self.es.tell(self._asked, list(-np.asarray(fs, dtype=float)))


class BOSampler(Sampler):
    """Gaussian-process expected improvement over visited points (App. A.3), on scikit-learn's GP.

    Fits ``GaussianProcessRegressor`` (Matern 5/2 + white noise, normalised targets) to the history and
    returns the candidate, among ``n_candidates`` uniform points, with the highest expected improvement.
    """

    def __init__(
        self, lo: np.ndarray, hi: np.ndarray, n_candidates: int = 500, xi: float = 0.01, seed: int = 0
    ) -> None:
        super().__init__(lo, hi)
        self.n_candidates, self.xi, self.seed = n_candidates, xi, seed

    def propose(self, history_x: np.ndarray, history_f: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        cand = self.uniform(self.n_candidates, rng)
        if len(history_x) < 2:
            return cand[:1]
        gp_mod = require("sklearn.gaussian_process", "bench", "The 'bo' sampler")
        kernels = require("sklearn.gaussian_process.kernels", "bench", "The 'bo' sampler")
        norm = require("scipy.stats", "bench", "The 'bo' sampler").norm
        matern = kernels.Matern(length_scale=0.5, nu=2.5)
        kernel = kernels.ConstantKernel(1.0) * matern + kernels.WhiteKernel(1e-3)
        gp = gp_mod.GaussianProcessRegressor(kernel=kernel, normalize_y=True, random_state=self.seed)
        scale = lambda x: 2.0 * (x - self.lo) / (self.hi - self.lo) - 1.0  # noqa: E731
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # GP hyperparameter bound warnings are expected on tiny data
            gp.fit(scale(history_x), history_f)
        mu, sd = gp.predict(scale(cand), return_std=True)
        best = history_f.max()
        z = (mu - best - self.xi) / np.maximum(sd, 1e-9)
        ei = (mu - best - self.xi) * norm.cdf(z) + sd * norm.pdf(z)
        return cand[[int(np.argmax(ei))]]


class LogScaledSampler(Sampler):
    """Any sampler run on log-scaled weight magnitudes: targets spread over decades, not over the box.

    Reward weights that work often differ by orders of magnitude (a distance weight next to velocity
    penalties 100x smaller); uniform points in the box almost never have such ratios. Each weight ``w`` is
    mapped to ``u = sign(w) * max(0, 1 + log10(|w| / M) / decades)`` (``M``: ``hi``, or ``|lo|`` for
    ``w < 0``), a box ``[0, 1]``, ``[-1, 0]`` or ``[-1, 1]`` per coordinate; ``inner`` proposes (and its
    novelty is measured) there, and its points map back as ``w = sign(u) * M * 10^(-decades (1 - |u|))``,
    clipped into ``[lo, hi]``: uniform ``u`` is a uniform sign and a log-uniform magnitude in
    ``[M 10^-decades, M]``.

    Args:
        inner: The sampler, built on :meth:`scaled_box` of ``(lo, hi)``.
        lo: Lower bounds ``[d]`` of the weights.
        hi: Upper bounds ``[d]``.
        decades: Orders of magnitude the magnitudes span.
    """

    def __init__(self, inner: Sampler, lo: np.ndarray, hi: np.ndarray, decades: float = 3.0) -> None:
        super().__init__(lo, hi)
        if not float(decades) > 0:
            raise ValueError(f"decades must be > 0, got {decades}")
        self.inner, self.decades = inner, float(decades)
        self.needs_evaluation = inner.needs_evaluation
        self.pos = np.maximum(self.hi, 0.0)  # M for w >= 0
        self.neg = np.maximum(-self.lo, 0.0)  # M for w < 0

    @staticmethod
    def scaled_box(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The box of ``u`` for weights in ``[lo, hi]``: ``-1`` where ``lo < 0`` else 0, ``1`` where
        ``hi > 0`` else 0."""
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        return np.where(lo < 0, -1.0, 0.0), np.where(hi > 0, 1.0, 0.0)

    def to_unit(self, w: np.ndarray) -> np.ndarray:
        """``u`` of weights ``w [..., d]``."""
        w = np.asarray(w, dtype=np.float64)
        m = np.where(w >= 0, self.pos, self.neg)
        mag = np.divide(np.abs(w), m, out=np.zeros_like(w), where=m > 0)
        with np.errstate(divide="ignore"):
            u = np.maximum(0.0, 1.0 + np.log10(mag) / self.decades)
        return np.sign(w) * u

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """Weights of ``u [..., d]``, clipped into the box."""
        u = np.asarray(u, dtype=np.float64)
        m = np.where(u >= 0, self.pos, self.neg)
        w = np.sign(u) * m * 10.0 ** (-self.decades * (1.0 - np.abs(u)))
        return np.clip(w, self.lo, self.hi)

    def propose(self, history_x: np.ndarray, history_f: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return self.from_unit(self.inner.propose(self.to_unit(history_x), history_f, rng))

    def tell(self, xs: np.ndarray, fs: np.ndarray) -> None:
        self.inner.tell(self.to_unit(xs), fs)

    def state_dict(self) -> dict[str, Any]:
        return self.inner.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.inner.load_state_dict(state)


#: Where a sampler proposes: the box itself, or log-scaled magnitudes (:class:`LogScaledSampler`).
SPACES = ("linear", "log")


def make_sampler(
    name: str,
    lo: np.ndarray,
    hi: np.ndarray,
    seed: int = 0,
    space: str = "linear",
    decades: float = 3.0,
    **kwargs: Any,
) -> Sampler:
    """Build a sampler by name; ``kwargs`` go to its constructor. ``space="log"`` wraps it in a
    :class:`LogScaledSampler` spanning ``decades``.

    Raises:
        ValueError: If ``name`` is not one of :data:`SAMPLERS` or ``space`` not one of :data:`SPACES`.
    """
    if space not in SPACES:
        raise ValueError(f"unknown sampler space {space!r}; valid choices: {', '.join(SPACES)}")
    if space == "log":
        u_lo, u_hi = LogScaledSampler.scaled_box(lo, hi)
        inner = make_sampler(name, u_lo, u_hi, seed=seed, **kwargs)
        return LogScaledSampler(inner, lo, hi, decades)
    if name == "random":
        return RandomSampler(lo, hi)
    if name == "rnd":
        return RNDSampler(lo, hi, seed=seed, **kwargs)
    if name == "cem":
        return CEMSampler(lo, hi, **kwargs)
    if name == "cma":
        return CMASampler(lo, hi, seed=seed, **kwargs)
    if name == "bo":
        return BOSampler(lo, hi, seed=seed, **kwargs)
    raise ValueError(f"unknown sampler {name!r}; valid choices: {', '.join(SAMPLERS)}")
