"""Steps the task's :class:`~morse.tasks.vec_env.VecEnv` into a RolloutBatch, on the env's device; and
evaluates a policy as users measure it.

The runner only talks to a VecEnv: the task's own (``Task.make_vec_env``) or, for a Gymnasium task,
:class:`~morse.inner.gym_vec_env.GymVecEnv`, which evaluates the terms and judges success. Observations,
actions and the ``[T, N, K]`` reward components stay on the device for the whole rollout; what the logs
and ``P`` need (which episodes ended, their success, length and term sums) crosses to the host once, at
the rollout's end.

Episodes persist across rollouts by default (as in SB3, CleanRL and rsl-rl): a rollout goes on from where
the last one stopped, episodes still running at its end are bootstrapped by the critic and finish in a later
rollout. The first rollout starts from resets seeded from ``(seed, epoch 0, env index)``. A checkpoint saves
the env's mid-episode state (:meth:`VecEnv.state_dict`; for Gymnasium envs :mod:`morse.inner.env_state`),
so ``--resume`` continues the episodes bit for bit; an env that cannot be saved has its episodes restarted
on resume (:meth:`TaskRunner.load_state_dict` says so). With ``persistent=False`` every rollout restarts
every env from ``(seed, epoch, env index)`` and cuts the episodes still running (not judged); then a
rollout must be at least as long as an episode (:meth:`TaskRunner.check_rollout`).

Training-time success (``P``) counts episodes in the order they *started* (:class:`StartOrder`), so short
episodes are not over-counted. :meth:`TaskRunner.evaluate` scores the deterministic policy on exactly ``n``
fresh episodes, one per env slot per round (SB3's ``evaluate_policy`` convention), in envs of its own.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from morse.inner.env_factory import build_vec_env, check_step
from morse.inner.episodes import Key, StartOrder
from morse.inner.storage import EpisodeRecord, RolloutBatch, RolloutBuffer
from morse.tasks.task import Task, TaskError
from morse.tasks.vec_env import VecEnv, VecStep

Policy = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
#: ``obs [N, obs_dim] -> actions`` (or ``(actions, logp)``: the first is taken).
Act = Callable[[torch.Tensor], torch.Tensor | tuple[torch.Tensor, torch.Tensor]]
#: ``(raw obs [N, obs_dim], update statistics) -> policy-space obs [N, obs_dim]``.
ObsTransform = Callable[[torch.Tensor, bool], torch.Tensor]

#: Evaluation resets are seeded from ``(seed, _EVAL_STREAM, round, slot)``, training from (seed, epoch, i).
_EVAL_STREAM = 0x4556414C
_UNKNOWN_LIMIT = 10_000  # steps without a finished episode before warning, for envs with no known limit


def _env_seed(seed: int, epoch: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, epoch, index]).generate_state(1)[0])


def _eval_seed(seed: int, round_: int, slot: int) -> int:
    return int(np.random.SeedSequence([seed, _EVAL_STREAM, round_, slot]).generate_state(1)[0])


class TaskRunner:
    """``N`` environments of one task, stepped together on ``device``.

    Args:
        task: The task.
        n_envs: Parallel environments.
        seed: Base seed of the environments' resets.
        persistent: Carry episodes across rollouts (the default; see the module docstring).
        env_workers: Gymnasium tasks: 0 steps every env in this process; 1 steps the second half in a worker
            process (:mod:`morse.inner.stepper`; same results, less wall time when a core is free).
        env_backend: Gymnasium tasks: ``"local"``, ``"gym-sync"`` or ``"gym-async"``
            (:func:`morse.inner.stepper.make_envs`).
        n_steps: The rollout length the runner will be asked for; checked by :meth:`check_rollout`.
        device: Where observations, actions and rewards live (the VecEnv's device).

    Raises:
        ValueError: ``n_steps`` cannot hold an episode with ``persistent=False``.
    """

    def __init__(
        self,
        task: Task,
        n_envs: int,
        seed: int,
        persistent: bool = True,
        env_workers: int = 0,
        env_backend: str = "local",
        n_steps: int | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.task, self.n_envs, self.seed, self.persistent = task, n_envs, seed, persistent
        self.device = torch.device(device)
        self._stepping = (env_workers, env_backend)
        self.env = build_vec_env(task, n_envs, seed, self.device, env_workers, env_backend)
        try:
            self.obs_dim, self.action_space = int(self.env.obs_dim), self.env.action_space
            self.max_episode_steps, self._limit_source = self._episode_limit()
            if n_steps is not None:
                self.check_rollout(n_steps)
        except (TaskError, ValueError):
            self.env.close()
            raise
        self.names = task.term_names
        self.obs = torch.zeros(n_envs, self.obs_dim, device=self.device)
        self.start = [0] * n_envs  # step at which each env's episode in progress started
        self.t = 0  # steps taken by every training env
        self.episodes_done = 0
        self.order = StartOrder()
        self._released: list[tuple[int, EpisodeRecord]] = []
        self._live = False  # the envs hold episodes in progress (persistent mode, after a rollout)
        self._last_finish = 0  # step of the last finished episode
        self._warned = False
        self._eval: VecEnv | None = None

    # ----------------------------------------------------------------------------------------- checks
    def _episode_limit(self) -> tuple[int | None, str]:
        """The longest an episode can last: the env's time limit, else ``Task.defaults['episode_steps']``."""
        if self.env.max_episode_steps is not None:
            return int(self.env.max_episode_steps), "the env's time limit"
        if "episode_steps" in self.task.defaults:
            return int(self.task.defaults["episode_steps"]), "Task.defaults['episode_steps']"
        return None, "unknown"

    def check_rollout(self, n_steps: int) -> None:
        """Refuse rollouts that cannot hold an episode when every rollout restarts the envs.

        Raises:
            ValueError: ``persistent=False`` and episodes may last longer than ``n_steps`` (names both).
        """
        limit = self.max_episode_steps
        if not self.persistent and limit is not None and limit > n_steps:
            raise ValueError(
                f"task {self.task.name!r}: episodes last up to {limit} steps ({self._limit_source}) but "
                f"n_steps={n_steps}; with persistent_episodes=False every rollout restarts the envs, so "
                f"no episode longer than {n_steps} steps could finish and be judged. Use "
                f"persistent_episodes=True (the default) or n_steps >= {limit}"
            )

    def _check_progress(self, n_steps: int) -> None:
        """Warn (once) when no episode has finished for an episode limit's worth of steps."""
        idle = self.t - self._last_finish
        limit = self.max_episode_steps or _UNKNOWN_LIMIT
        if idle >= limit and not self._warned:
            self._warned = True
            warnings.warn(
                f"task {self.task.name!r}: no episode has finished in the last {idle} steps of each env "
                f"(n_steps={n_steps} per rollout, episode limit {self.max_episode_steps} from "
                f"{self._limit_source}): R_task never fires and P is never judged. Check the env's time "
                f"limit or Task.defaults['episode_steps']",
                RuntimeWarning,
                stacklevel=3,
            )

    # ----------------------------------------------------------------------------------------- training
    @property
    def steps(self) -> int:
        """Steps every training env has taken (the start step of the next rollout)."""
        return self.t

    def frontier(self) -> Key:
        """``(start, env)`` of the oldest episode in progress (after a rollout every env has one)."""
        return min((s, i) for i, s in enumerate(self.start))

    def _start_rollout(self, epoch: int) -> None:
        """Fresh resets seeded from ``(seed, epoch, i)`` unless the episodes in progress carry on."""
        if self.persistent and self._live:
            return
        self.obs = self.env.reset([_env_seed(self.seed, epoch, i) for i in range(self.n_envs)])
        self.start = [self.t] * self.n_envs
        self._live = self.persistent

    def _step(self, actions: torch.Tensor, check: bool) -> VecStep:
        step = self.env.step(actions)
        if check:  # the first step of each rollout: a VecEnv's shapes do not change from step to step
            check_step(self.task, step, self.n_envs, self.obs_dim, len(self.names))
        self.obs = step.obs
        self.t += 1
        return step

    def _finish(self, buf: RolloutBuffer, t0: int) -> list[tuple[Key, EpisodeRecord]]:
        """The rollout's finished episodes as ``((start step, env), record)``, in finish order; advances each
        env's start step past them."""
        at, success, length, sums = buf.finished()
        out = []
        for (t, i), ok, n, s in zip(at, success, length, sums, strict=True):
            record = EpisodeRecord(bool(ok), int(n), dict(zip(self.names, s, strict=True)))
            out.append(((self.start[i], i), record))
            self.start[i] = t0 + t + 1
        if at:
            self._last_finish = t0 + at[-1][0] + 1
        self.episodes_done += len(out)
        return out

    @staticmethod
    def _transform(obs_transform: ObsTransform | None) -> ObsTransform:
        # A copy always: an identity transform would hand back the env's tensor, which it may reuse.
        if obs_transform is None:
            return lambda o, _u: o.clone()
        return lambda o, u: torch.as_tensor(obs_transform(o, u)).clone()

    @torch.no_grad()
    def collect(
        self, policy: Policy, n_steps: int, epoch: int, obs_transform: ObsTransform | None = None
    ) -> tuple[RolloutBatch, list[EpisodeRecord]]:
        """Run ``n_steps`` steps in every env (persistent: from where the last call ended).

        Args:
            policy: ``obs [N, obs_dim] -> (actions, logp [N])``, on policy-space observations.
            n_steps: T.
            epoch: Seeds this epoch's resets (the first rollout's, or every one's with ``persistent=False``).
            obs_transform: ``(raw [N, obs_dim], update) -> policy-space obs`` (e.g. running normalisation,
                updated at every step); the batch stores its output, terms and success see raw observations.

        Returns:
            The batch and the records of the episodes that finished, in finish order (for logs; ``P``
            reads :meth:`take_released`).
        """
        transform = self._transform(obs_transform)
        self._start_rollout(epoch)
        t0 = self.t
        buf = RolloutBuffer()
        for t in range(n_steps):
            obs = transform(self.obs, True)
            actions, logp = policy(obs)
            buf.add(obs, actions, logp, self._step(actions, check=t == 0))
        batch = buf.batch(transform(self.obs, False), transform)
        if not bool(torch.isfinite(batch.rewards).all()):
            raise TaskError(
                f"task {self.task.name!r}: non-finite term values in the rollout of epoch {epoch}"
            )
        finished = self._finish(buf, t0)
        self.order.add(finished)
        frontier = self.frontier()
        self._released += [(k[0], r) for k, r in self.order.release(frontier)]
        if not self.persistent:
            self.order.cut(frontier)  # the episodes still running are cut: so are the ones begun after them
        self._check_progress(n_steps)
        return batch, [r for _, r in finished]

    def take_released(self) -> list[tuple[int, EpisodeRecord]]:
        """``(start step, record)`` of the episodes released since the last call, in start order: every
        episode that started before the oldest one still running (:class:`StartOrder`)."""
        out, self._released = self._released, []
        return out

    # ----------------------------------------------------------------------------------------- evaluation
    def _eval_env(self, n: int) -> VecEnv:
        """``n`` envs of evaluation's own (built once): training's episodes are never touched."""
        if self._eval is None or self._eval.num_envs != n:
            if self._eval is not None:
                self._eval.close()
            workers, backend = self._stepping
            seed = int(np.random.SeedSequence([self.seed, _EVAL_STREAM, n]).generate_state(1)[0])
            self._eval = build_vec_env(
                self.task, n, seed, self.device, workers if n >= 2 else 0, backend, "evaluation "
            )
        return self._eval

    @torch.no_grad()
    def evaluation_episodes(
        self, act: Act, n_episodes: int, seed: int, obs_transform: ObsTransform | None = None
    ) -> list[tuple[int, int, EpisodeRecord]]:
        """Exactly ``n_episodes`` fresh episodes of ``act``, as ``(round, slot, record)`` in that order.

        ``S = min(n_envs, n_episodes)`` slots; in round ``r`` slot ``i`` runs one episode from a reset
        seeded from ``(seed, r, i)`` (a stream disjoint from training's) while ``r * S + i < n_episodes``;
        a slot whose episode of the round has ended (or that has none) idles: it is stepped with the others,
        nothing it does counts. Rounds go on until ``n_episodes``. Which episodes count is fixed before any
        is run, so their lengths bias nothing. ``obs_transform`` is applied frozen (statistics not updated).

        Args:
            act: ``obs [S, obs_dim] -> actions``, e.g. :meth:`morse.inner.policy.Actor.mode`.

        Raises:
            TaskError: An episode ran past the episode limit (names the round, the slots, the steps).
        """
        if n_episodes < 1:
            raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
        env = self._eval_env(min(self.n_envs, n_episodes))
        done: list[tuple[int, int, EpisodeRecord]] = []
        for rnd in range(-(-n_episodes // env.num_envs)):
            slots = list(range(min(env.num_envs, n_episodes - rnd * env.num_envs)))
            obs = env.reset([_eval_seed(seed, rnd, i) for i in slots], slots)
            done += self._evaluation_round(env, act, obs, slots, rnd, obs_transform)
        return sorted(done, key=lambda x: (x[0], x[1]))

    def _evaluation_round(
        self,
        env: VecEnv,
        act: Act,
        obs: torch.Tensor,
        slots: list[int],
        rnd: int,
        transform: ObsTransform | None,
    ) -> list[tuple[int, int, EpisodeRecord]]:
        """Step ``env`` until the episode of every slot in ``slots`` has ended; their records."""
        limit = self.max_episode_steps or _UNKNOWN_LIMIT
        out: list[tuple[int, int, EpisodeRecord]] = []
        running = list(slots)
        for t in range(limit + 1):
            if not running:
                break
            if t == limit:
                raise TaskError(
                    f"task {self.task.name!r}: evaluation round {rnd}: the episodes of slots {running} "
                    f"ran {limit} steps ({self._limit_source}) without ending"
                )
            a = act(obs if transform is None else transform(obs, False))
            step = env.step(a[0] if isinstance(a, tuple) else a)
            check_step(self.task, step, env.num_envs, self.obs_dim, len(self.names))
            ended = step.done.tolist()
            if any(ended[i] for i in running):
                ok, length, sums = step.success.tolist(), step.length.tolist(), step.term_sums.tolist()
                out += [
                    (
                        rnd,
                        i,
                        EpisodeRecord(
                            bool(ok[i]), int(length[i]), dict(zip(self.names, sums[i], strict=True))
                        ),
                    )
                    for i in running
                    if ended[i]
                ]
            running = [i for i in running if not ended[i]]
            obs = step.obs
        return out

    def evaluate(
        self, act: Act, n_episodes: int, seed: int, obs_transform: ObsTransform | None = None
    ) -> float:
        """Success rate over exactly ``n_episodes`` fresh episodes (:meth:`evaluation_episodes`)."""
        episodes = self.evaluation_episodes(act, n_episodes, seed, obs_transform)
        return float(np.mean([r.success for _, _, r in episodes]))

    # ----------------------------------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        """The runner's part of a checkpoint (taken between rollouts; reads the env, changes nothing)."""
        state: dict[str, Any] = {
            "steps": self.t,
            "episodes_done": self.episodes_done,
            "pending": sorted(self.order.pending.items()),
            "released": list(self._released),
            "last_finish": self._last_finish,
            "warned": self._warned,
            "start": list(self.start),
            "live": self._live,
            "episodes": None,
        }
        if self._live:
            env_state = self.env.state_dict()
            if env_state is not None:
                state["episodes"] = {"obs": self.obs.cpu().clone(), "env": env_state}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> bool:
        """Restore :meth:`state_dict`.

        Returns:
            False when episodes were in progress but the env's state could not be saved: they are
            restarted (fresh seeded resets at the next rollout; the caller should record it); else True.
        """
        self.t, self.episodes_done = int(state["steps"]), int(state["episodes_done"])
        self.order.pending = {tuple(k): r for k, r in state["pending"]}
        self._released = list(state["released"])
        self._last_finish, self._warned = int(state["last_finish"]), bool(state["warned"])
        self.start = list(state["start"])
        self._live = False
        if not state["live"]:
            return True
        if state["episodes"] is None:
            self.order.cut(self.frontier())
            return False
        self.env.load_state_dict(state["episodes"]["env"])
        self.obs = state["episodes"]["obs"].to(self.device)
        self._live = True
        return True

    def close(self) -> None:
        self.env.close()
        if self._eval is not None:
            self._eval.close()
