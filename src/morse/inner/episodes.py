"""The episodes of a rollout: the trace of an episode in progress, and the order in which finished episodes
count towards the training-time success rate.

:class:`EpisodeTrace` holds what a Gymnasium task's success function judges: the whole episode
(:class:`morse.inner.gym_vec_env.GymVecEnv` keeps one per env; checkpoints pickle them).

:class:`StartOrder` is the rule that makes the training-time success rate ``P`` unbiased: a finished
episode is released only once every episode that started before it (ordered by ``(start step, env)``) has
finished. Which episodes are released then depends on when they started, never on how they ended, so short
(e.g. failed) episodes are not over-counted the way "the episodes that finished by now" over-counts them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from morse.inner.storage import EpisodeRecord

#: ``(start step, env index)``: the order in which episodes started.
Key = tuple[int, int]


@dataclass
class EpisodeTrace:
    """Buffers of one episode in progress, started at step ``start`` of its env set."""

    start: int = 0
    obs: list[np.ndarray] = field(default_factory=list)
    actions: list[Any] = field(default_factory=list)
    infos: list[dict] = field(default_factory=list)
    terms: dict[str, list[float]] = field(default_factory=dict)


class StartOrder:
    """Finished episodes held back until every episode that started before them has finished.

    The released stream is the sequence of all episodes in start order, delayed by at most one episode
    length. An episode's outcome does not decide when it starts (only the episodes before it in its env
    do), so the outcomes in start order are i.i.d. under a fixed policy and any window of them estimates the
    success probability without the short-episode bias.
    """

    def __init__(self) -> None:
        self.pending: dict[Key, EpisodeRecord] = {}

    def add(self, finished: list[tuple[Key, EpisodeRecord]]) -> None:
        self.pending.update(finished)

    def release(self, frontier: Key | None) -> list[tuple[Key, EpisodeRecord]]:
        """The pending episodes that started before ``frontier`` (the oldest one still running), in start
        order."""
        ready = sorted(k for k in self.pending if frontier is None or k < frontier)
        return [(k, self.pending.pop(k)) for k in ready]

    def cut(self, frontier: Key | None) -> None:
        """The episodes in progress were abandoned (fresh resets): drop the pending ones that started after
        the oldest of them, so that the stream stays "every episode that started before a point"."""
        if frontier is not None:
            self.pending = {k: r for k, r in self.pending.items() if k < frontier}
