"""MORSE's outer loop between rsl-rl iterations (paper Alg. 2): weight steps, exploration, best point.

The same decisions as :class:`morse.trainer.trainer.Trainer`, on morse's own parts: the reward weights
(:class:`morse.weights.weights.RewardWeights`), the hypergradient weight step
(:func:`morse.trainer.hyperstep.hyper_step`), the explorer with its trigger and RND sampler
(:class:`morse.outer.explorer.Explorer`) and the method presets (:func:`morse.trainer.config.method_spec`).
Per iteration: before the policy update, record ``(c, P)`` for the explorer (a new best point is
snapshotted: weights and policy); after it, the weight step every ``grad_every`` iterations, then every
``explore_every`` iterations wait (the policy still improves), jump (new constant weights, policy reset)
or return to the best point. The policy is the host's (:class:`Host`): this module never touches it.
"""

from __future__ import annotations

import copy
import dataclasses
from collections import deque
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import torch

from morse.integrations.rsl_rl.config import MorseConfig
from morse.outer.explorer import Explorer, ExplorerConfig
from morse.outer.samplers import make_sampler
from morse.trainer.config import method_spec
from morse.trainer.hyperstep import hyper_step
from morse.trainer.trainer import EpochLog
from morse.weights.weights import RewardWeights


class Host(Protocol):
    """What the outer loop needs from the algorithm that owns the policy."""

    global_step: int

    def snapshot(self) -> dict[str, Any]:
        """A deep copy of the policy's state (actor, critic, optimiser, ...)."""

    def restore(self, snap: dict[str, Any]) -> None:
        """Restore a :meth:`snapshot`."""

    def reset_policy(self, seed: int) -> None:
        """Re-initialise the actor and the critic's last layer (and the optimiser), seeded."""


def initial_weights(
    cfg: MorseConfig, names: Sequence[str], rng: np.random.Generator, configured: dict[str, float] | None
) -> np.ndarray:
    """The initial constant weights ``[K]``: ``init_weights`` by name, the env's configured weights for
    ``oracle``, else uniform in the box.

    Raises:
        ValueError: Unknown names, values outside the box, or ``oracle`` without weights to use.
    """
    lo, hi = cfg.bounds
    given = cfg.init_weights
    if given is None and method_spec(cfg.method).oracle:
        if configured is None:
            raise ValueError(
                "MorsePPO: method 'oracle' needs algorithm.morse.init_weights, or an env with configured "
                "weights (MorseVecEnv over a RewardManager)"
            )
        given = configured
    if given is None:
        return rng.uniform(lo, hi, size=len(names))
    unknown = sorted(set(given) - set(names))
    if unknown:
        raise ValueError(
            f"algorithm.morse.init_weights: unknown components {unknown}; the env has {list(names)}"
        )
    c = np.array([float(given.get(n, 0.0)) for n in names])
    bad = {n: float(v) for n, v in zip(names, c, strict=True) if not (np.isfinite(v) and lo <= v <= hi)}
    if bad:
        raise ValueError(f"algorithm.morse.init_weights: {bad} outside the bounds [{lo}, {hi}]")
    return c


class OuterLoop:
    """The outer loop's state and decisions (see the module docstring).

    Args:
        cfg: MORSE's settings.
        names: The reward components' names, ``("task", *terms)``.
        obs_dim: Size of ``w(s)``'s input (for state-dependent weights).
        device: Where the weights live.
        configured: The env's configured weights (for ``oracle``), or None.
    """

    def __init__(
        self,
        cfg: MorseConfig,
        names: Sequence[str],
        obs_dim: int,
        device: str | torch.device,
        configured: dict[str, float] | None = None,
    ) -> None:
        self.cfg, self.tcfg, self.spec = cfg, cfg.train_config(), method_spec(cfg.method)
        self.names = tuple(names)
        self.rng = np.random.default_rng(cfg.seed)
        self.init_weights = initial_weights(cfg, self.names, self.rng, configured)
        # delta_psi's layers draw from the global RNG: fork it, so rsl-rl's stream (actions, minibatches)
        # is the one plain PPO would see.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.weights = RewardWeights(
                self.init_weights,
                cfg.bounds,
                obs_dim,
                cfg.state_dependent and self.spec.gradient and not self.spec.oracle,
            ).to(device)
        self.weight_opt = self._weight_optimizer()
        self.explorer: Explorer | None = None
        if self.spec.explorer is not None:
            lo, hi = cfg.bounds
            kw = {"normalize": True} if (self.spec.explorer == "morse" and self.spec.sampler == "rnd") else {}
            sampler = make_sampler(
                self.spec.sampler, np.full(len(names), lo), np.full(len(names), hi), seed=cfg.seed, **kw
            )
            if sampler.needs_evaluation:
                raise ValueError(f"MorsePPO: sampler {self.spec.sampler!r} needs candidate evaluations")
            ecfg = ExplorerConfig.preset(self.spec.explorer, cfg.explore_every, cfg.alpha)
            if self.spec.gate is not None:
                ecfg = dataclasses.replace(ecfg, gate=self.spec.gate)
            ecfg = dataclasses.replace(ecfg, floor_below=cfg.jump_floor_below)
            self.explorer = Explorer(sampler, ecfg, self.rng)
        self.log = EpochLog()
        self.recent: deque[bool] = deque(maxlen=cfg.perf_episodes)
        self.recent_since = 0
        self.win_prev: list[list[float]] = []
        self.win_cur: list[list[float]] = []
        self.since_jump = 0
        self.iteration = 0
        self.resets = 0
        self.best_state: dict[str, Any] | None = None
        self.last_event: str | None = None
        self._judged = False
        self._windows = self.spec.explorer == "morse" and self.spec.wait

    def _weight_optimizer(self) -> torch.optim.Optimizer:
        return torch.optim.SGD(self.weights.param_groups(self.cfg.lr_coef, self.cfg.lr_net))

    # ------------------------------------------------------------------------------ episodes and P
    def record_episodes(
        self, success: Sequence[bool], component_sums: Sequence[Sequence[float]], started: Sequence[int]
    ) -> None:
        """Episodes ended: each success counts for ``P`` if its episode started since the last jump (step
        ``started >= recent_since``); their component sums ``[K]`` join the inner-convergence window (kept
        only where a ``morse`` explorer reads it)."""
        self.recent.extend(bool(s) for s, t in zip(success, started, strict=True) if t >= self.recent_since)
        if self._windows:
            self.win_cur.extend(component_sums)

    def perf(self) -> float | None:
        """``P``: success rate of the most recent ``perf_episodes`` episodes since the last jump."""
        return float(np.mean(self.recent)) if self.recent else None

    # ------------------------------------------------------------------------------ one iteration
    def before_update(self, host: Host) -> None:
        """Record ``(c, P)`` once ``P`` is judged; snapshot a new best point."""
        perf = self.perf()
        self._judged = perf is not None and len(self.recent) >= min(self.cfg.perf_episodes, 10)
        if self.explorer is not None and self._judged and self.explorer.record(self.weights.constant(), perf):
            self.best_state = self._snapshot(host)

    def after_update(
        self, host: Host, learner: Any, batch: Any, total_iterations: int | None
    ) -> dict[str, Any]:
        """The weight step and the exploration check after the policy update; returns the stats."""
        perf, judged = self.perf(), self._judged
        norm, event = None, None
        if self.spec.gradient and self.iteration % self.cfg.grad_every == 0:
            if judged and self.cfg.freeze_at_success is not None and perf >= self.cfg.freeze_at_success:
                self.log.frozen_steps += 1
            else:
                self.log.grad_steps += 1
                step = hyper_step(learner, self.weights, self.weight_opt, self.tcfg, batch)
                self.log.neumann_skips += int(step.skipped)
                self.log.weight_updates += step.updates
                norm = step.norm
                every = self.spec.random_reset_every
                if every and self.log.grad_steps % every == 0:
                    self._jump(host, self.rng.uniform(*self.cfg.bounds, size=len(self.names)), False)
                    event = "random-reset"
        self.since_jump += 1
        if self.explorer is not None:
            left = 10**9 if total_iterations is None else total_iterations - self.iteration - 1
            event = self._explore(host, perf, judged, left) or event
        self.iteration += 1
        self.last_event = event
        return {
            "perf": perf,
            "hypergrad_norm": norm,
            "event": event,
            "weights": dict(zip(self.names, self.weights.constant().tolist(), strict=True)),
            **dataclasses.asdict(self.log),
        }

    def _explore(self, host: Host, perf: float | None, judged: bool, steps_left: int) -> str | None:
        if (self.iteration + 1) % self.cfg.explore_every != 0 or not judged:
            return None
        if self._inner_still_improving():
            self.win_prev, self.win_cur = self.win_cur, []
            return "wait"
        decision = self.explorer.check(perf, steps_left)
        self.win_prev, self.win_cur = self.win_cur, []
        if decision.action == "jump":
            self._jump(host, decision.candidates[0], self.spec.reset_policy)
            self.log.jumps += 1
            return "jump"
        if decision.action == "return" and self.best_state is not None:
            self._restore(host, self.best_state)
            self._forget(host)
            self.log.returns += 1
            return "return"
        return None

    def _inner_still_improving(self) -> bool:
        """``Trainer._inner_still_improving``: is the mean shaped episode return (under the current ``c``)
        of the last window still growing by more than ``inner_converge_tol`` over the one before?"""
        cfg = self.cfg
        if (
            self.spec.explorer != "morse"
            or not self.spec.wait
            or self.since_jump > cfg.inner_patience * cfg.explore_every
            or (cfg.wait_needs_success and (self.perf() or 0.0) <= 0.0)
        ):
            return False
        if not self.win_prev or not self.win_cur:
            return True
        c = self.weights.constant()
        prev = float(np.mean(np.asarray(self.win_prev) @ c))
        cur = float(np.mean(np.asarray(self.win_cur) @ c))
        return cur - prev > cfg.inner_converge_tol * 0.5 * (abs(prev) + abs(cur)) + 1e-9

    def _jump(self, host: Host, c: np.ndarray, reset_policy: bool) -> None:
        self.weights.set_constant(c)
        self.weight_opt = self._weight_optimizer()
        if reset_policy:
            seed = int(np.random.SeedSequence([self.cfg.seed, self.resets]).generate_state(1)[0])
            host.reset_policy(seed)
            self.resets += 1
        self._forget(host)

    def _forget(self, host: Host) -> None:
        """After a jump or a return: only episodes that start from the next step count for ``P``."""
        self.recent.clear()
        self.recent_since = host.global_step
        self.win_prev, self.win_cur, self.since_jump = [], [], 0

    def _snapshot(self, host: Host) -> dict[str, Any]:
        return {
            "policy": host.snapshot(),
            "weights": copy.deepcopy(self.weights.state_dict()),
            "weight_opt": copy.deepcopy(self.weight_opt.state_dict()),
        }

    def _restore(self, host: Host, snap: dict[str, Any]) -> None:
        host.restore(snap["policy"])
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
