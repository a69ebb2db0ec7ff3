"""The outer loop's exploration policy, shared by the synthetic optimiser and the RL trainer.

The explorer sees a stream of (point, performance) records and, at each check, answers *stay*, *jump*
(with candidates to move to) or *return* (to the best point seen). A "point" is a weight vector; in RL the
caller attaches the policy trained under it as an opaque ``payload`` (a checkpoint), so returning to the
best point restores both.

Two presets matter:

* ``paper`` is Alg. 1 exactly: at every check, if the improvement since the previous check is below alpha,
  jump with probability ``1 - P`` to a point picked by the sampler.
* ``morse`` (our default) keeps that trigger and adds what the synthetic benchmark showed it lacks:
  the reference for "improvement" is re-based after a jump; no jump is taken when fewer than ``reserve``
  steps remain (too little budget to climb), and instead the search returns to the best point when it is
  better than the current one; the final answer is the best point if it beats the final iterate. Because
  the best point is never lost, a jump is cheap insurance: once improvement stalls, ``morse`` jumps with
  probability ``max(1 - P, min_jump_prob)`` (1 by default: always, unless ``P = 1``) instead of ``1 - P``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

import numpy as np

from morse.outer.samplers import Sampler
from morse.outer.trigger import ExplorationTrigger

Gate = Literal["never", "always", "performance"]


@dataclass(frozen=True)
class ExplorerConfig:
    """How and when to explore.

    Attributes:
        gate: ``never`` (gradient only), ``always`` (periodic jumps), ``performance`` (Alg. 1's trigger).
        alpha: Improvement threshold of the trigger.
        rebase_after_jump: Measure the next improvement from the first record after a jump (ours) rather
            than from the previous check, which lay in another basin (paper).
        reserve: Never jump when fewer than this many steps remain (0 = paper).
        return_to_best: When a jump is due but refused for lack of budget, and at the end, go back to the
            best point if it beats the current one (ours).
        min_jump_prob: Floor on the trigger's jump probability ``1 - P`` when ``P < 1`` (0 = paper).
        floor_below: The floor applies only while ``P`` is below this (1.0: at every ``P < 1``); at or above
            it the trigger jumps with the paper's ``1 - P``.
    """

    gate: Gate = "performance"
    alpha: float = 0.01
    rebase_after_jump: bool = False
    reserve: int = 0
    return_to_best: bool = False
    min_jump_prob: float = 0.0
    floor_below: float = 1.0

    @classmethod
    def preset(cls, name: str, explore_every: int, alpha: float = 0.01) -> ExplorerConfig:
        """Config for ``none``, ``periodic``, ``paper`` or ``morse``."""
        if name == "none":
            return cls(gate="never", alpha=alpha)
        if name == "periodic":
            return cls(gate="always", alpha=alpha)
        if name == "paper":
            return cls(gate="performance", alpha=alpha)
        if name == "morse":
            # min_jump_prob = 1: jump whenever improvement stalls below P = 1 (tuned on landscape seeds
            # 100..109: average 0.900 with the paper's 1 - P, 0.914 with a floor of 0.5, 0.943 with 1.0).
            return cls(
                gate="performance",
                alpha=alpha,
                rebase_after_jump=True,
                reserve=explore_every,
                return_to_best=True,
                min_jump_prob=1.0,
            )
        raise ValueError(f"unknown explorer preset {name!r}; valid choices: none, periodic, paper, morse")


class Decision(NamedTuple):
    """What to do at a check.

    Attributes:
        action: ``stay``, ``jump`` or ``return``.
        candidates: For ``jump``, candidate points ``[m, d]``; evaluate them all and call
            :meth:`Explorer.commit` when ``m > 1`` or the sampler needs evaluation, else move to row 0.
    """

    action: Literal["stay", "jump", "return"]
    candidates: np.ndarray | None = None


@dataclass
class _Best:
    x: np.ndarray | None = None
    f: float = -np.inf
    payload: Any = None


@dataclass
class Explorer:
    """Stateful exploration policy (see module docstring).

    Args:
        sampler: Where to jump.
        config: When to jump.
        rng: Random generator for the trigger and the sampler.
    """

    sampler: Sampler
    config: ExplorerConfig
    rng: np.random.Generator
    history_x: list[np.ndarray] = field(default_factory=list)
    history_f: list[float] = field(default_factory=list)
    best: _Best = field(default_factory=_Best)
    ref_perf: float | None = None
    n_jumps: int = 0
    n_returns: int = 0

    def __post_init__(self) -> None:
        self.trigger = ExplorationTrigger(
            self.config.alpha, self.config.min_jump_prob, self.config.floor_below
        )

    def record(self, x: np.ndarray, perf: float, payload: Any = None) -> bool:
        """Record an evaluated point; returns True if it is the new best (the caller may then save state)."""
        x = np.asarray(x, dtype=np.float64).copy()
        self.history_x.append(x)
        self.history_f.append(float(perf))
        if self.ref_perf is None and self.config.rebase_after_jump:
            self.ref_perf = float(perf)
        if perf > self.best.f:
            self.best = _Best(x, float(perf), payload)
            return True
        return False

    def set_best_payload(self, payload: Any) -> None:
        """Attach a payload (e.g. a checkpoint path) to the current best point."""
        self.best.payload = payload

    def check(self, perf: float, steps_left: int) -> Decision:
        """Decide at a check.

        Args:
            perf: Current performance ``P`` in ``[0, 1]``.
            steps_left: Steps (evaluations / outer updates) still available.
        """
        cfg = self.config
        prev, self.ref_perf = self.ref_perf, float(perf)
        if cfg.gate == "never":
            return Decision("stay")
        fire = cfg.gate == "always" or self.trigger.should_explore(perf, prev, self.rng)
        if not fire:
            return Decision("stay")
        if steps_left < cfg.reserve:
            if cfg.return_to_best and self.best.f > perf:
                self.n_returns += 1
                self.ref_perf = self.best.f
                return Decision("return")
            return Decision("stay")
        hx = np.asarray(self.history_x, dtype=np.float64).reshape(len(self.history_x), self.sampler.dim)
        cand = self.sampler.propose(hx, np.asarray(self.history_f), self.rng)
        self.n_jumps += 1
        if cfg.rebase_after_jump:
            self.ref_perf = None
        return Decision("jump", cand)

    def commit(self, candidates: np.ndarray, values: np.ndarray) -> int:
        """Report evaluations of jump candidates; returns the index of the one to move to (the best)."""
        self.sampler.tell(candidates, values)
        return int(np.argmax(values))

    def final(self, x: np.ndarray, perf: float) -> tuple[np.ndarray, float, bool]:
        """The answer at the end: ``(x, perf, returned)``; the best point if ``return_to_best`` and better."""
        if self.config.return_to_best and self.best.x is not None and self.best.f > perf:
            return self.best.x, self.best.f, True
        return np.asarray(x), float(perf), False

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit for bit."""
        return {
            "history_x": [x.tolist() for x in self.history_x],
            "history_f": list(self.history_f),
            "best": {
                "x": None if self.best.x is None else self.best.x.tolist(),
                "f": self.best.f,
                "payload": self.best.payload,
            },
            "ref_perf": self.ref_perf,
            "n_jumps": self.n_jumps,
            "n_returns": self.n_returns,
            "rng": self.rng.bit_generator.state,
            "sampler": self.sampler.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.history_x = [np.asarray(x) for x in state["history_x"]]
        self.history_f = list(state["history_f"])
        b = state["best"]
        self.best = _Best(None if b["x"] is None else np.asarray(b["x"]), b["f"], b["payload"])
        self.ref_perf, self.n_jumps, self.n_returns = state["ref_perf"], state["n_jumps"], state["n_returns"]
        self.rng.bit_generator.state = state["rng"]
        self.sampler.load_state_dict(state["sampler"])
