"""The performance-gated exploration trigger of MORSE (paper Alg. 1, line 1 and line 3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ExplorationTrigger:
    """Decides whether to explore at a check.

    Explore only when the improvement since the previous check is below ``alpha`` and then with probability
    ``1 - P``, where ``P`` in ``[0, 1]`` is the current performance (success rate). At ``P = 1`` it never
    fires; at ``P = 0`` it always fires once improvement stalls.

    Attributes:
        alpha: Improvement threshold (Alg. 1's alpha).
        min_prob: Floor on the jump probability below ``P = 1``: ``max(1 - P, min_prob)`` (0 = Alg. 1). With
            a remembered best point to return to, a jump from a good-but-not-perfect point is cheap
            insurance, so our ``morse`` preset explores more than ``1 - P`` would.
        floor_below: ``min_prob`` applies only while ``P`` is below this; at or above it the probability is
            Alg. 1's ``1 - P`` (1.0: the floor holds at every ``P < 1``).
    """

    alpha: float = 0.01
    min_prob: float = 0.0
    floor_below: float = 1.0

    def should_explore(self, perf: float, prev_perf: float | None, rng: np.random.Generator) -> bool:
        """Whether to jump now.

        Args:
            perf: Current performance ``P`` in ``[0, 1]``.
            prev_perf: Performance at the previous check (None at the first check: improvement is 0).
            rng: Random generator for the ``1 - P`` draw.
        """
        improvement = 0.0 if prev_perf is None else perf - prev_perf
        if improvement >= self.alpha:
            return False
        p = float(np.clip(perf, 0.0, 1.0))
        floor = self.min_prob if p < self.floor_below else 0.0
        prob = 0.0 if p >= 1.0 else max(1.0 - p, floor)
        return bool(rng.random() < prob)
