"""A RewardManager's terms as morse components, the mjlab Oracle, and the velocity tasks' success
(:mod:`morse.integrations.mjlab`'s docstring)."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch

from morse.integrations.rsl_rl.env import EpisodeStats
from morse.tasks.task import TaskError

SuccessFn = Callable[[EpisodeStats], torch.Tensor]

#: A weight-0 term whose function's name matches this is a cost: its component gets sign -1.
_COST_NAME = re.compile(r"penalty|cost|_l1$|_l2$|limits")


@dataclass(frozen=True)
class RewardTerms:
    """A RewardManager's terms as morse components ``sign_k * func_k * scale``.

    Attributes:
        names: Term names, in the manager's order.
        weights: Configured weights (0 for the terms mjlab skips).
        signs: ``sign(w_k)``, or for a weight-0 term the sign chosen for it (see the module docstring).
        scale: ``step_dt`` where the env scales rewards by dt, else 1.
        params: Each term's ``params`` (e.g. a tracking kernel's ``std``).
    """

    names: tuple[str, ...]
    weights: tuple[float, ...]
    signs: tuple[float, ...]
    scale: float
    params: tuple[dict[str, Any], ...]

    @classmethod
    def from_cfg(cls, env_cfg: Any, zero_weight_signs: Mapping[str, float] | None = None) -> RewardTerms:
        """The terms of an mjlab ``ManagerBasedRlEnvCfg`` (``None`` entries dropped, as mjlab does).

        Raises:
            TaskError: ``zero_weight_signs`` names a term that is not weight-0, or a sign other than +-1.
        """
        rewards = [(n, c) for n, c in env_cfg.rewards.items() if c is not None]
        names = tuple(n for n, _ in rewards)
        weights = tuple(float(c.weight) for _, c in rewards)
        given = dict(zero_weight_signs or {})
        bad = sorted(n for n in given if n not in names or weights[names.index(n)] != 0.0)
        if bad:
            zero = [n for n, w in zip(names, weights, strict=True) if w == 0.0]
            raise TaskError(f"zero_weight_signs: {bad} are not weight-0 terms; the weight-0 terms: {zero}")
        if any(s not in (1, -1) for s in given.values()):
            raise TaskError(f"zero_weight_signs must be +1 or -1, got {given}")
        signs = tuple(
            math.copysign(1.0, w) if w != 0.0 else float(given.get(n, _default_sign(c.func)))
            for (n, c), w in zip(rewards, weights, strict=True)
        )
        step_dt = float(env_cfg.sim.mujoco.timestep * env_cfg.decimation)
        scale = step_dt if env_cfg.scale_rewards_by_dt else 1.0
        return cls(names, weights, signs, scale, tuple(dict(c.params) for _, c in rewards))

    def raw_mean(self, stats: EpisodeStats, name: str) -> torch.Tensor:
        """Per-step mean of term ``name``'s function value over each episode, ``[N]``."""
        k = self.names.index(name)
        return stats.term_mean(name) / (self.signs[k] * self.scale)


def _default_sign(func: Any) -> float:
    name = getattr(func, "__name__", type(func).__name__)
    return -1.0 if _COST_NAME.search(name) else 1.0


def oracle_weights(terms: RewardTerms, bounds: tuple[float, float]) -> tuple[dict[str, float], float]:
    """The configured weight magnitudes as morse weights, scaled by one factor to fit ``bounds``.

    Returns:
        ``({"task": 0, name: c * |w|}, c)`` with ``c = min(1, hi / max |w|)``: under these weights the
        shaped reward is ``c`` times mjlab's own.

    Raises:
        TaskError: The bounds exclude 0 (the weight-0 terms' and ``task``'s Oracle weight).
    """
    lo, hi = bounds
    if not lo <= 0.0 < hi:
        raise TaskError(f"mjlab: the Oracle needs 0 inside the bounds (weight-0 terms, 'task'), got {bounds}")
    top = max(abs(w) for w in terms.weights)
    c = 1.0 if top <= hi else hi / top
    return {"task": 0.0, **{n: abs(w) * c for n, w in zip(terms.names, terms.weights, strict=True)}}, c


@dataclass(frozen=True)
class VelocityCriteria:
    """The paper's Unitree-A1 success (``tab:definition``: L2 tracking error < 0.22, L2 action rate < 40),
    judged on episode means of the velocity task's terms.

    An episode succeeds when it reaches the time limit (the robot did not fall) and

    * its linear tracking kernel ``exp(-e^2 / std^2)`` (mjlab's ``track_linear_velocity``, ``e`` the base
      velocity error) has a per-step mean of at least ``exp(-tracking_error^2 / std^2)``: the error
      implied by the mean kernel, ``std * sqrt(-ln mean)``, is below ``tracking_error`` (by Jensen, a bound
      no stricter than the RMS error's);
    * its action rate ``||a_t - a_{t-1}||^2`` (``action_rate_l2``) has a per-step mean below ``action_rate``.

    Attributes:
        tracking_error: Velocity tracking error bound, m/s.
        action_rate: Bound on the per-step mean of the squared action change (raw policy actions).
        tracking_term: The tracking kernel's term name.
        action_rate_term: The action-rate term's name.
    """

    tracking_error: float = 0.22
    action_rate: float = 40.0
    tracking_term: str = "track_linear_velocity"
    action_rate_term: str = "action_rate_l2"

    def success_fn(self, terms: RewardTerms) -> SuccessFn:
        """The criterion over ``terms``' components.

        Raises:
            TaskError: A term is missing, or the tracking term has no ``std`` param.
        """
        missing = [n for n in (self.tracking_term, self.action_rate_term) if n not in terms.names]
        if missing:
            raise TaskError(f"VelocityCriteria: no reward terms {missing}; the env has {list(terms.names)}")
        std = terms.params[terms.names.index(self.tracking_term)].get("std")
        if std is None:
            raise TaskError(f"VelocityCriteria: term {self.tracking_term!r} has no 'std' param")
        kernel_min = math.exp(-((self.tracking_error / float(std)) ** 2))

        def success(stats: EpisodeStats) -> torch.Tensor:
            tracking = terms.raw_mean(stats, self.tracking_term) >= kernel_min
            smooth = terms.raw_mean(stats, self.action_rate_term) < self.action_rate
            return stats.time_out & tracking & smooth

        return success
