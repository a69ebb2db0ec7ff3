"""N env slots with their episodes in progress: the per-step code shared by training rollouts and evaluation.

:meth:`EnvSlots.step` steps every env once, computes the task's heuristic terms, closes the episodes that
ended (success judged on the whole episode) and resets their envs. A slot whose trace is None is *idle*: its
env is stepped with the others (the env sets step together) but nothing it does is recorded; evaluation
idles a slot once its episode of the round has finished.

:class:`StartOrder` is the rule that makes the training-time success rate ``P`` unbiased: a finished
episode is released only once every episode that started before it (ordered by ``(start step, env)``) has
finished. Which episodes are released then depends on when they started, never on how they ended, so short
(e.g. failed) episodes are not over-counted the way "the episodes that finished by now" over-counts them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from morse.inner.stepper import GymVectorEnvs, LocalEnvs
from morse.inner.storage import EpisodeRecord
from morse.tasks.task import Episode, Task, TaskError, evaluate_term, judge_success

#: ``(start step, env index)``: the order in which episodes started.
Key = tuple[int, int]


@dataclass
class EpisodeTrace:
    """Buffers of one episode in progress, started at step ``start`` of its env set."""

    start: int
    obs: list[np.ndarray] = field(default_factory=list)
    actions: list[Any] = field(default_factory=list)
    infos: list[dict] = field(default_factory=list)
    terms: dict[str, list[float]] = field(default_factory=dict)


@dataclass
class StepOut:
    """What one :meth:`EnvSlots.step` produced, per env.

    Attributes:
        terms: Heuristic term values, ``[N, n_terms]`` (0 for idle slots).
        success: 1 where a successful episode ended at this step (``R_task``), ``[N]``.
        done: 1 where an episode ended at this step (terminated or truncated), ``[N]``.
        finished: ``((start, env), record)`` of every recorded episode that ended at this step.
        truncated: ``{env: final raw observation}`` of the recorded episodes that hit their time limit
            without terminating (the state the critic bootstraps from).
    """

    terms: np.ndarray
    success: np.ndarray
    done: np.ndarray
    finished: list[tuple[Key, EpisodeRecord]]
    truncated: dict[int, np.ndarray] = field(default_factory=dict)


class EnvSlots:
    """``N`` envs stepped together, each with its current observation and its episode in progress.

    Args:
        envs: The env set.
        task: The task (terms, success).
        obs_dim: Flattened observation size.
    """

    def __init__(self, envs: LocalEnvs | GymVectorEnvs, task: Task, obs_dim: int) -> None:
        self.envs, self.task, self.n = envs, task, envs.n_envs
        self.names = task.term_names
        self.action_space = envs.action_space
        self.discrete = isinstance(self.action_space, gym.spaces.Discrete)
        self.obs = np.zeros((self.n, obs_dim), dtype=np.float32)
        self.traces: list[EpisodeTrace | None] = [None] * self.n
        self.t = 0  # steps taken by every env of the set
        self.episodes_done = 0

    def check_obs(self, obs: Any, i: int, where: str) -> np.ndarray:
        """Flattened float32 observation; NaN/inf stops the run with the env and the step."""
        arr = np.asarray(obs, dtype=np.float32).reshape(-1)
        if not np.isfinite(arr).all():
            raise TaskError(
                f"task {self.task.name!r}: non-finite observation from env {i} at {where}: {arr.tolist()[:8]}"
            )
        return arr

    def reset(self, i: int, seed: int | None, where: str) -> None:
        """Reset env ``i`` (``seed``: None continues its own RNG) and open its next episode."""
        self.obs[i] = self.check_obs(self.envs.reset(i, seed=seed)[0], i, where)
        self.traces[i] = self._open(self.t)

    def _open(self, start: int) -> EpisodeTrace:
        return EpisodeTrace(start, terms={n: [] for n in self.names})

    def env_actions(self, a: np.ndarray) -> Any:
        """Actions as the envs take them: ints (Discrete), or clipped to the box once for all envs (Box)."""
        if self.discrete:
            return [int(x) for x in a]
        return np.clip(a, self.action_space.low, self.action_space.high)

    def step(self, actions: np.ndarray, where: str, reopen: bool) -> StepOut:
        """Step every env once and close the episodes that ended.

        Args:
            actions: The policy's actions, ``[N, *act_shape]``.
            where: The step, for error messages (e.g. ``"step 3 of epoch 7"``).
            reopen: After an episode ends, open the env's next one (training); else the slot idles
                (evaluation). The env is reset either way (no seed: its own RNG goes on).
        """
        a_env = self.env_actions(actions)
        results = self.envs.step(a_env)
        out = StepOut(
            np.zeros((self.n, len(self.names)), dtype=np.float32),
            np.zeros(self.n, dtype=np.float32),
            np.zeros(self.n, dtype=np.float32),
            [],
        )
        for i, (nxt, _, terminated, truncated, info) in enumerate(results):
            nxt = self.check_obs(nxt, i, where)
            tr = self.traces[i]
            if tr is not None:
                self._record(i, tr, a_env[i], nxt, info, out, where)
            if terminated or truncated:
                out.done[i] = 1.0
                if tr is not None:
                    record = self._close(tr, nxt, bool(terminated), bool(truncated))
                    out.success[i] = float(record.success)
                    out.finished.append(((tr.start, i), record))
                    if truncated and not terminated:
                        out.truncated[i] = nxt
                nxt = self.check_obs(self.envs.reset(i)[0], i, where)
                self.traces[i] = self._open(self.t + 1) if reopen else None
            self.obs[i] = nxt
        self.t += 1
        return out

    def _record(
        self, i: int, tr: EpisodeTrace, act: Any, nxt: np.ndarray, info: dict, out: StepOut, where: str
    ) -> None:
        """Env ``i``'s step into its trace and into ``out.terms``."""
        at = f"env {i}, {where}, episode {self.episodes_done}"
        for j, name in enumerate(self.names):
            v = evaluate_term(name, self.task.terms[name], self.obs[i], act, nxt, info, at)
            out.terms[i, j] = v
            tr.terms[name].append(v)
        tr.obs.append(self.obs[i].copy())
        tr.actions.append(act)
        tr.infos.append(info)

    def _close(self, tr: EpisodeTrace, nxt: np.ndarray, terminated: bool, truncated: bool) -> EpisodeRecord:
        """Judge the finished episode of ``tr``."""
        terms = {m: np.asarray(v) for m, v in tr.terms.items()}
        ep = Episode(
            np.asarray(tr.obs), np.asarray(tr.actions), nxt, tr.infos, terms, terminated, truncated,
            self.episodes_done,
        )  # fmt: skip
        ok = judge_success(self.task, ep)
        self.episodes_done += 1
        return EpisodeRecord(ok, ep.length, {m: float(v.sum()) for m, v in terms.items()})

    def frontier(self) -> Key | None:
        """``(start, env)`` of the oldest episode in progress (None: none)."""
        return min(((tr.start, i) for i, tr in enumerate(self.traces) if tr is not None), default=None)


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
