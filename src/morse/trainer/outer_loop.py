"""MORSE's outer loop (paper Alg. 2), shared by our trainer and by the rsl-rl integration.

The outer loop owns the reward weights and everything that decides about them: ``P`` (the success rate of
the episodes started since the last jump), the hypergradient weight step
(:func:`morse.trainer.hyperstep.hyper_step`), the explorer with its trigger and sampler
(:class:`morse.outer.explorer.Explorer`) and, for our ``morse`` method, the best point seen (the weights
plus the policy trained under them). The policy belongs to a :class:`Host` (our
:class:`~morse.trainer.trainer.Trainer`, or rsl-rl's ``MorsePPO``); the loop only asks it to snapshot,
restore and reset it.

Per iteration the host calls :meth:`OuterLoop.record_episodes` as episodes end,
:meth:`~OuterLoop.before_update` before its policy update (record ``(c, P)``; a new best point is
snapshotted) and :meth:`~OuterLoop.after_update` after it: the weight step every ``grad_every``
iterations, then every ``explore_every`` iterations wait (the policy still improves), jump (new constant
weights, policy reset) or return to the best point.
"""

from __future__ import annotations

import copy
import dataclasses
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from morse.outer.explorer import Explorer, ExplorerConfig
from morse.outer.samplers import make_sampler
from morse.trainer.config import MethodSpec, TrainConfig
from morse.trainer.hyperstep import hyper_step
from morse.weights.weights import RewardWeights


@dataclass
class EpochLog:
    """Counters that persist across iterations (and checkpoints)."""

    env_steps: int = 0
    neumann_skips: int = 0
    weight_updates: int = 0
    grad_steps: int = 0
    frozen_steps: int = 0
    jumps: int = 0
    returns: int = 0


@dataclass
class OuterStep:
    """What :meth:`OuterLoop.after_update` did in one iteration.

    Attributes:
        hypergrad_norm: ``||dJ/dc||`` of the weight step's first update (None: no step, no task signal or
            a failed solve).
        gate: The signal gate of that update (None without a weight step).
        event: ``"random-reset"``, ``"wait"``, ``"jump"``, ``"return"`` or None.
    """

    hypergrad_norm: float | None = None
    gate: float | None = None
    event: str | None = None


class Host(Protocol):
    """What the outer loop needs from whoever owns the policy."""

    @property
    def global_step(self) -> int:
        """Env steps (per env) taken so far: episodes that start from the next one count for ``P``."""

    def snapshot(self) -> dict[str, Any]:
        """A deep copy of the policy's state (its keys must not be ``"weights"`` or ``"weight_opt"``)."""

    def restore(self, snap: dict[str, Any]) -> None:
        """Restore a :meth:`snapshot` (it may be handed the snapshot dict with the loop's keys added)."""

    def reset_policy(self, index: int) -> None:
        """A jump's policy reset, the ``index``-th of the run (0, 1, ...; a host that seeds its resets
        derives the seed from it)."""


def make_explorer(
    spec: MethodSpec, cfg: TrainConfig, k: int, bounds: tuple[float, float], rng: np.random.Generator
) -> Explorer | None:
    """The method's explorer over the box ``bounds^k`` (None for methods without one).

    Raises:
        ValueError: The method's sampler needs candidate evaluations, which RL does not provide.
    """
    if spec.explorer is None:
        return None
    lo, hi = bounds
    kw = {"normalize": True} if (spec.explorer == "morse" and spec.sampler == "rnd") else {}
    sampler = make_sampler(
        spec.sampler,
        np.full(k, lo),
        np.full(k, hi),
        seed=cfg.seed,
        space=cfg.explore_space,
        decades=cfg.explore_decades,
        **kw,
    )
    if sampler.needs_evaluation:
        raise ValueError(
            f"sampler {spec.sampler!r} needs candidate evaluations, which RL does not provide; use random, "
            f"rnd or bo"
        )
    ecfg = ExplorerConfig.preset(spec.explorer, cfg.explore_every, cfg.alpha)
    if spec.gate is not None:
        ecfg = dataclasses.replace(ecfg, gate=spec.gate)
    ecfg = dataclasses.replace(ecfg, floor_below=cfg.jump_floor_below)
    return Explorer(sampler, ecfg, rng)


class OuterLoop:
    """The outer loop's state and decisions (see the module docstring).

    Args:
        cfg: The run's configuration (its outer-loop fields: ``grad_every``, ``explore_every``, ``lr_coef``,
            ``perf_episodes``, ...).
        spec: The method's preset (:func:`morse.trainer.config.method_spec`).
        weights: The reward weights, built by the caller (their parameters draw from its RNG stream).
        init_weights: The initial constant weights ``[K]`` (kept for the run's summary).
        rng: The run's generator: the explorer's draws and Gradient w/ Reset's resets.
    """

    def __init__(
        self,
        cfg: TrainConfig,
        spec: MethodSpec,
        weights: RewardWeights,
        init_weights: np.ndarray,
        rng: np.random.Generator,
    ) -> None:
        self.cfg, self.spec = cfg, spec
        self.weights = weights
        self.weight_opt = self._weight_optimizer()
        self.init_weights = np.asarray(init_weights)
        self.rng = rng
        self.bounds = (weights.lo, weights.hi)
        self.explorer = make_explorer(spec, cfg, weights.k, self.bounds, rng)
        self.log = EpochLog()
        # P's episodes: started since the last jump or return (``recent_since``, a host step), the most recent
        # ``perf_episodes`` of them, in the order the host releases them.
        self.recent: deque[bool] = deque(maxlen=cfg.perf_episodes)
        self.recent_since = 0
        # Per-episode component sums ``[K]`` of the current and previous check windows (the inner gate's).
        self.win_prev: list[list[float]] = []
        self.win_cur: list[list[float]] = []
        self._windows = spec.explorer == "morse" and spec.wait
        self.since_jump = 0
        self.iteration = 0
        self.resets = 0
        self.best_state: dict[str, Any] | None = None
        self._perf: float | None = None
        self._judged = False

    def _weight_optimizer(self) -> torch.optim.Optimizer:
        """Plain SGD for ``weight_step="rms"`` and ``"log"`` (:func:`hyper_step` hands it gradients already
        scaled to the step it wants); Adam for ``"adam"``, its ``eps`` negligible so that the step does not
        depend on the hypergradient's scale. A new one (fresh moments) after every jump."""
        groups = self.weights.param_groups(self.cfg.lr_coef, self.cfg.lr_net)
        if self.cfg.weight_step == "adam":
            return torch.optim.Adam(groups, betas=(0.9, 0.999), eps=1e-12)
        return torch.optim.SGD(groups)

    # ------------------------------------------------------------------------------ episodes and P
    def record_episodes(self, success: Iterable[bool], started: Iterable[int]) -> None:
        """Episodes ended: each counts for ``P`` if it started since the last jump (``started >=
        recent_since``, host steps)."""
        self.recent.extend(bool(s) for s, t in zip(success, started, strict=True) if t >= self.recent_since)

    def add_window(self, rows: Iterable[Sequence[float]]) -> None:
        """Ended episodes' component sums ``[K]`` (success first) for the inner-convergence gate (kept only
        where a ``morse`` explorer reads them)."""
        if self._windows:
            self.win_cur.extend(list(r) for r in rows)

    def perf(self) -> float | None:
        """``P``: success rate of the most recent ``perf_episodes`` episodes since the last jump (None before
        any ended)."""
        return float(np.mean(self.recent)) if self.recent else None

    # ------------------------------------------------------------------------------ one iteration
    def before_update(self, host: Host) -> None:
        """Before the policy update: judge ``P`` (enough episodes since the last jump) and, once judged,
        record ``(c, P)`` for the explorer; a new best point is snapshotted."""
        self._perf = perf = self.perf()
        self._judged = perf is not None and len(self.recent) >= min(self.cfg.perf_episodes, 10)
        if self.explorer is not None and self._judged and self.explorer.record(self.weights.constant(), perf):
            self.best_state = self._snapshot(host)

    @property
    def judged(self) -> bool:
        """Whether ``P`` was judged at the last :meth:`before_update`."""
        return self._judged

    @property
    def last_perf(self) -> float | None:
        """``P`` as the last :meth:`before_update` read it (what that iteration's decisions used)."""
        return self._perf

    def after_update(
        self,
        host: Host,
        learner: Any,
        batch: Any,
        steps_left: int,
        window: Iterable[Sequence[float]] = (),
    ) -> OuterStep:
        """After the policy update (Alg. 2's order): the weight step, then the exploration check.

        Args:
            host: The policy's owner.
            learner: What :func:`hyper_step` differentiates (``actor``, ``inner_objective``, ...).
            batch: The iteration's rollout, as :func:`hyper_step` reads it.
            steps_left: Iterations left in the run (the explorer's budget reserve).
            window: The iteration's ended episodes' component sums, for :meth:`add_window`.
        """
        out = OuterStep()
        if self.spec.gradient and self.iteration % self.cfg.grad_every == 0:
            out.hypergrad_norm, out.gate, out.event = self._weight_step(host, learner, batch)
        self.add_window(window)
        self.since_jump += 1
        if self.explorer is not None:
            out.event = self._explore(host, steps_left) or out.event
        self.iteration += 1
        return out

    def _weight_step(
        self, host: Host, learner: Any, batch: Any
    ) -> tuple[float | None, float | None, str | None]:
        """The hypergradient step (unless frozen at success) and Gradient w/ Reset's random reset."""
        cfg, perf = self.cfg, self._perf
        # freeze_at_success: while the judged success is saturated, the weights that gave it are kept.
        if self._judged and cfg.freeze_at_success is not None and perf >= cfg.freeze_at_success:
            self.log.frozen_steps += 1
            return None, None, None
        self.log.grad_steps += 1
        step = hyper_step(learner, self.weights, self.weight_opt, cfg, batch)
        self.log.neumann_skips += int(step.skipped)
        self.log.weight_updates += step.updates
        every = self.spec.random_reset_every
        if every and self.log.grad_steps % every == 0:
            self.jump(host, self.rng.uniform(*self.bounds, size=self.weights.k), reset_policy=False)
            return step.norm, step.gate, "random-reset"
        return step.norm, step.gate, None

    def _explore(self, host: Host, steps_left: int) -> str | None:
        """Every ``explore_every`` iterations (once P is judged): wait, jump or return to the best point."""
        if (self.iteration + 1) % self.cfg.explore_every != 0 or not self._judged:
            return None
        if self._inner_still_improving():
            self.win_prev, self.win_cur = self.win_cur, []
            return "wait"
        decision = self.explorer.check(self._perf, steps_left)
        self.win_prev, self.win_cur = self.win_cur, []
        if decision.action == "jump":
            self.jump(host, decision.candidates[0], self.spec.reset_policy)
            self.log.jumps += 1
            return "jump"
        if decision.action == "return" and self.best_state is not None:
            self._restore(host, self.best_state)
            self._forget(host)
            self.log.returns += 1
            return "return"
        return None

    def _inner_still_improving(self) -> bool:
        """Our ``morse`` only: is the policy still improving its shaped return (so not converged yet)?

        The paper's first deployment guideline (App. A.1) is to let the inner loop converge before judging
        the weights; a jump while the policy is still learning discards weights before they had a chance.
        We compare the mean shaped episode return (under the current constant weights) of the episodes since
        the previous check with those of the window before; while it still grows by more than
        ``inner_converge_tol`` (relative), or fewer than two windows passed since the last jump, the check is
        postponed, for at most ``inner_patience`` windows after a jump.

        With ``wait_needs_success`` (the calibrated tasks' default) only weights that have shown some success
        are waited for: at ``P = 0`` the check goes ahead once the try has lasted ``min_try_epochs`` (0 by
        default: at once; ``inner_patience`` does not cut it short). That suits tasks where a policy under
        good weights succeeds within one check window or within ``min_try_epochs``, not those where success
        comes late and waiting at ``P = 0`` pays off (REINFORCE on CartPole).
        """
        cfg = self.cfg
        if not self._windows:
            return False
        if cfg.wait_needs_success and (self.perf() or 0.0) <= 0.0:
            return self.since_jump < cfg.min_try_epochs  # the minimum try holds whatever the patience
        if self.since_jump > cfg.inner_patience * cfg.explore_every:
            return False
        if not self.win_prev or not self.win_cur:
            return True  # fewer than two windows since the jump: too early to call it converged
        c = self.weights.constant()
        prev = float(np.mean(np.asarray(self.win_prev) @ c))
        cur = float(np.mean(np.asarray(self.win_cur) @ c))
        return cur - prev > cfg.inner_converge_tol * 0.5 * (abs(prev) + abs(cur)) + 1e-9

    # ------------------------------------------------------------------------------ jumps and points
    def jump(self, host: Host, c: np.ndarray, reset_policy: bool) -> None:
        """Set new constant weights ``c [K]`` (``delta_psi`` zeroed, a fresh weight optimiser), reset the
        host's policy if asked, and forget ``P``'s episodes."""
        self.weights.set_constant(c)
        self.weight_opt = self._weight_optimizer()
        if reset_policy:
            host.reset_policy(self.resets)
            self.resets += 1
        self._forget(host)

    def _forget(self, host: Host) -> None:
        """After a jump or a return: only episodes that start from the host's next step count for ``P``."""
        self.recent.clear()
        self.recent_since = host.global_step
        self.win_prev, self.win_cur, self.since_jump = [], [], 0

    def _snapshot(self, host: Host) -> dict[str, Any]:
        return {
            **host.snapshot(),
            "weights": copy.deepcopy(self.weights.state_dict()),
            "weight_opt": copy.deepcopy(self.weight_opt.state_dict()),
        }

    def _restore(self, host: Host, snap: dict[str, Any]) -> None:
        host.restore(snap)
        self.weights.load_state_dict(copy.deepcopy(snap["weights"]))
        self.weight_opt = self._weight_optimizer()
        self.weight_opt.load_state_dict(copy.deepcopy(snap["weight_opt"]))

    def finish(self, host: Host) -> bool:
        """Return to the best point if it beats the current one (``morse``); returns whether it did."""
        if self.explorer is None or self.best_state is None:
            return False
        perf = self.perf()
        _, _, returned = self.explorer.final(self.weights.constant(), -1.0 if perf is None else perf)
        if returned:
            self._restore(host, self.best_state)
        return returned

    # ------------------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        return {
            "weights": self.weights.state_dict(),
            "weight_opt": self.weight_opt.state_dict(),
            "explorer": None if self.explorer is None else self.explorer.state_dict(),
            "best_state": self.best_state,
            "recent": list(self.recent),
            "recent_since": self.recent_since,
            "windows": (self.win_prev, self.win_cur, self.since_jump),
            "iteration": self.iteration,
            "resets": self.resets,
            "log": dataclasses.asdict(self.log),
            "rng": self.rng.bit_generator.state,
            "init_weights": self.init_weights.tolist(),
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.weights.load_state_dict(s["weights"])
        self.weight_opt = self._weight_optimizer()
        self.weight_opt.load_state_dict(s["weight_opt"])
        if self.explorer is not None:
            self.explorer.load_state_dict(s["explorer"])
        self.best_state = s["best_state"]
        self.recent = deque(s["recent"], maxlen=self.cfg.perf_episodes)
        self.recent_since = s["recent_since"]
        win_prev, win_cur, self.since_jump = s["windows"]
        self.win_prev, self.win_cur = [list(r) for r in win_prev], [list(r) for r in win_cur]
        self.iteration, self.resets = s["iteration"], s["resets"]
        self.log = EpochLog(**s["log"])
        self.rng.bit_generator.state = s["rng"]
        self.init_weights = np.asarray(s["init_weights"])
