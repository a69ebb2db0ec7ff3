"""Steps the task's environments, computes every heuristic term, judges success, fills a RolloutBatch; and
evaluates a policy as users measure it.

Episodes persist across rollouts by default (as in SB3, CleanRL and rsl-rl): a rollout goes on from where
the last one stopped, episodes still running at its end are bootstrapped by the critic and finish in a later
rollout. The first rollout starts from resets seeded from ``(seed, epoch 0, env index)``. A checkpoint saves
the envs' mid-episode states (:mod:`morse.inner.env_state`: MuJoCo's integration state and RNGs, or the
pickled env) with the traces of the episodes in progress, so ``--resume`` continues them bit for bit; an env
that cannot be saved has its episodes restarted on resume (:meth:`TaskRunner.load_state_dict` says so).
With ``persistent=False`` every rollout restarts every env from ``(seed, epoch, env index)`` and cuts the
episodes still running (not judged); then a rollout must be at least as long as an episode
(:meth:`TaskRunner.check_rollout`).

Training-time success (``P``) counts episodes in the order they *started* (:class:`StartOrder`), so short
episodes are not over-counted. :meth:`TaskRunner.evaluate` scores the deterministic policy on exactly ``n``
fresh episodes, one per env slot per round (SB3's ``evaluate_policy`` convention), in envs of its own.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from morse.inner.episodes import EnvSlots, EpisodeTrace, Key, StartOrder, StepOut
from morse.inner.stepper import GymVectorEnvs, LocalEnvs, make_envs
from morse.inner.storage import EpisodeRecord, RolloutBatch
from morse.tasks.task import Task, TaskError

Policy = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
#: ``obs [N, obs_dim] -> actions`` (or ``(actions, logp)``: the first is taken).
Act = Callable[[torch.Tensor], torch.Tensor | tuple[torch.Tensor, torch.Tensor]]
ObsTransform = Callable[[np.ndarray, bool], np.ndarray]

#: Evaluation resets are seeded from ``(seed, _EVAL_STREAM, round, slot)``, training from (seed, epoch, i).
_EVAL_STREAM = 0x4556414C
_UNKNOWN_LIMIT = 10_000  # steps without a finished episode before warning, for envs with no known limit


def _env_seed(seed: int, epoch: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, epoch, index]).generate_state(1)[0])


def _eval_seed(seed: int, round_: int, slot: int) -> int:
    return int(np.random.SeedSequence([seed, _EVAL_STREAM, round_, slot]).generate_state(1)[0])


def check_spaces(task: Task, env: gym.Env | LocalEnvs | GymVectorEnvs) -> None:
    """Refuse spaces the learners cannot handle, naming the task and the space."""
    obs_space, act_space = env.observation_space, env.action_space
    if not isinstance(obs_space, gym.spaces.Box):
        raise TaskError(
            f"task {task.name!r}: observation space {obs_space} is not a Box; "
            f"wrap the env (e.g. gymnasium.wrappers.FlattenObservation)"
        )
    if not isinstance(act_space, (gym.spaces.Discrete, gym.spaces.Box)):
        raise TaskError(f"task {task.name!r}: action space {act_space} is neither Discrete nor Box")
    if isinstance(act_space, gym.spaces.Box) and len(act_space.shape) != 1:
        raise TaskError(f"task {task.name!r}: Box action space must be 1-D, got shape {act_space.shape}")


class _Rollout:
    """The buffers of one rollout, ``T`` steps of ``N`` envs with ``K`` reward components."""

    def __init__(self, n_steps: int, n: int, obs_dim: int, k: int) -> None:
        self.obs = np.zeros((n_steps, n, obs_dim), dtype=np.float32)
        self.rewards = np.zeros((n_steps, n, k), dtype=np.float32)
        self.dones = np.zeros((n_steps, n), dtype=np.float32)
        self.actions: list[torch.Tensor] = []
        self.logp: list[torch.Tensor] = []
        self.truncated: list[tuple[int, int, np.ndarray]] = []  # (t, env, final raw obs)

    def add(self, t: int, obs: np.ndarray, actions: torch.Tensor, logp: torch.Tensor, out: StepOut) -> None:
        self.obs[t] = obs
        self.actions.append(actions)
        self.logp.append(logp)
        self.rewards[t, :, 0] = out.success
        self.rewards[t, :, 1:] = out.terms
        self.dones[t] = out.done
        self.truncated += [(t, i, o) for i, o in out.truncated.items()]

    def batch(self, last_obs: np.ndarray, transform: ObsTransform) -> RolloutBatch:
        """The rollout as a batch; ``transform`` (frozen) maps the truncated episodes' final observations to
        policy space as ``last_obs`` already is."""
        idx = torch.tensor([(t, i) for t, i, _ in self.truncated], dtype=torch.long).reshape(-1, 2)
        final = np.zeros((len(self.truncated), self.obs.shape[-1]), dtype=np.float32)
        if self.truncated:
            final = transform(np.stack([o for _, _, o in self.truncated]), False)
        return RolloutBatch(
            obs=torch.as_tensor(self.obs),
            actions=torch.stack(self.actions),
            logp=torch.stack(self.logp),
            rewards=torch.as_tensor(self.rewards),
            dones=torch.as_tensor(self.dones),
            last_obs=torch.as_tensor(last_obs),
            truncated_index=idx,
            truncated_obs=torch.as_tensor(final, dtype=torch.float32),
        )


class TaskRunner:
    """``N`` environments of one task, stepped together.

    Args:
        task: The task.
        n_envs: Parallel environments.
        seed: Base seed of the environments' resets.
        persistent: Carry episodes across rollouts (the default; see the module docstring).
        env_workers: 0 steps every env in this process; 1 steps the second half in a worker process
            (:mod:`morse.inner.stepper`; same results, less wall time when a core is free).
        env_backend: ``"local"``, ``"gym-sync"`` or ``"gym-async"`` (:func:`morse.inner.stepper.make_envs`).
        n_steps: The rollout length the runner will be asked for; checked by :meth:`check_rollout`.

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
    ) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.task, self.n_envs, self.seed, self.persistent = task, n_envs, seed, persistent
        self._stepping = (env_workers, env_backend)
        self.envs = make_envs(task.make_env, n_envs, task.name, env_workers, env_backend)
        try:
            check_spaces(task, self.envs)
            self.obs_dim = int(np.prod(self.envs.observation_space.shape))
            self.action_space = self.envs.action_space
            self.max_episode_steps, self._limit_source = self._episode_limit()
            if n_steps is not None:
                self.check_rollout(n_steps)
        except (TaskError, ValueError):
            self.envs.close()
            raise
        self.discrete = isinstance(self.action_space, gym.spaces.Discrete)
        self.names = task.term_names
        self.slots = EnvSlots(self.envs, task, self.obs_dim)
        self.order = StartOrder()
        self._released: list[tuple[int, EpisodeRecord]] = []
        self._live = False  # the slots hold episodes in progress (persistent mode, after a rollout)
        self._last_finish = 0  # step of the last finished episode
        self._warned = False
        self._eval: EnvSlots | None = None

    # ----------------------------------------------------------------------------------------- checks
    def _episode_limit(self) -> tuple[int | None, str]:
        """The longest an episode can last: the env's time limit, else ``Task.defaults['episode_steps']``."""
        if self.envs.max_episode_steps is not None:
            return int(self.envs.max_episode_steps), "the env's time limit"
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
        idle = self.slots.t - self._last_finish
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
        return self.slots.t

    @property
    def episodes_done(self) -> int:
        return self.slots.episodes_done

    def _start_rollout(self, epoch: int) -> None:
        """Fresh resets seeded from ``(seed, epoch, i)`` unless the episodes in progress carry on."""
        if self.persistent and self._live:
            return
        for i in range(self.n_envs):
            self.slots.reset(i, _env_seed(self.seed, epoch, i), f"the reset of epoch {epoch}")
        self._live = self.persistent

    def _finish(self, out: StepOut) -> list[EpisodeRecord]:
        """The step's finished episodes: queued for start-order release, returned in finish order."""
        self.order.add(out.finished)
        if out.finished:
            self._last_finish = self.slots.t
        return [r for _, r in out.finished]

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
        # A copy always: an identity transform would hand back the slots' array, which the step overwrites.
        transform = (
            (lambda o, _u: o.copy())
            if obs_transform is None
            else (lambda o, u: np.array(obs_transform(o, u)))
        )
        self._start_rollout(epoch)
        buf = _Rollout(n_steps, self.n_envs, self.obs_dim, len(self.names) + 1)
        records: list[EpisodeRecord] = []
        for t in range(n_steps):
            obs = transform(self.slots.obs, True)
            actions, logp = policy(torch.as_tensor(obs))
            out = self.slots.step(actions.numpy(), f"step {t} of epoch {epoch}", reopen=True)
            buf.add(t, obs, actions, logp, out)
            records += self._finish(out)
        frontier = self.slots.frontier()
        self._released += [(k[0], r) for k, r in self.order.release(frontier)]
        if not self.persistent:
            self.order.cut(frontier)  # the episodes still running are cut: so are the ones begun after them
        self._check_progress(n_steps)
        return buf.batch(transform(self.slots.obs, False), transform), records

    def take_released(self) -> list[tuple[int, EpisodeRecord]]:
        """``(start step, record)`` of the episodes released since the last call, in start order: every
        episode that started before the oldest one still running (:class:`StartOrder`)."""
        out, self._released = self._released, []
        return out

    # ----------------------------------------------------------------------------------------- evaluation
    def _eval_slots(self, n: int) -> EnvSlots:
        """``n`` env slots of evaluation's own (built once): training's episodes are never touched."""
        if self._eval is None or self._eval.n != n:
            if self._eval is not None:
                self._eval.envs.close()
            workers, backend = self._stepping
            envs = make_envs(self.task.make_env, n, self.task.name, workers if n >= 2 else 0, backend)
            self._eval = EnvSlots(envs, self.task, self.obs_dim)
        return self._eval

    @torch.no_grad()
    def evaluation_episodes(
        self, act: Act, n_episodes: int, seed: int, obs_transform: ObsTransform | None = None
    ) -> list[tuple[int, int, EpisodeRecord]]:
        """Exactly ``n_episodes`` fresh episodes of ``act``, as ``(round, slot, record)`` in that order.

        ``S = min(n_envs, n_episodes)`` slots; in round ``r`` slot ``i`` runs one episode from a reset
        seeded from ``(seed, r, i)`` (a stream disjoint from training's) while ``r * S + i < n_episodes``,
        then idles until every slot's episode of the round has finished; rounds go on until ``n_episodes``.
        Which episodes count is fixed before any is run, so their lengths bias nothing. ``obs_transform``
        is applied frozen (statistics not updated).

        Args:
            act: ``obs [S, obs_dim] -> actions``, e.g. :meth:`morse.inner.policy.Actor.mode`.

        Raises:
            TaskError: An episode ran past the episode limit (names the round, the slots, the steps).
        """
        if n_episodes < 1:
            raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
        slots = self._eval_slots(min(self.n_envs, n_episodes))
        limit = self.max_episode_steps or _UNKNOWN_LIMIT
        done: list[tuple[int, int, EpisodeRecord]] = []
        for rnd in range(-(-n_episodes // slots.n)):
            for i in range(min(slots.n, n_episodes - rnd * slots.n)):
                slots.reset(i, _eval_seed(seed, rnd, i), f"the reset of evaluation round {rnd}")
            for t in range(limit + 1):
                running = [i for i, tr in enumerate(slots.traces) if tr is not None]
                if not running:
                    break
                if t == limit:
                    raise TaskError(
                        f"task {self.task.name!r}: evaluation round {rnd}: the episodes of slots {running} "
                        f"ran {limit} steps ({self._limit_source}) without ending"
                    )
                obs = slots.obs if obs_transform is None else obs_transform(slots.obs, False)
                a = act(torch.as_tensor(obs))
                a = a[0] if isinstance(a, tuple) else a
                out = slots.step(a.numpy(), f"evaluation round {rnd}, step {t}", reopen=False)
                done += [(rnd, i, r) for (_, i), r in out.finished]
        return sorted(done, key=lambda x: (x[0], x[1]))

    def evaluate(
        self, act: Act, n_episodes: int, seed: int, obs_transform: ObsTransform | None = None
    ) -> float:
        """Success rate over exactly ``n_episodes`` fresh episodes (:meth:`evaluation_episodes`)."""
        episodes = self.evaluation_episodes(act, n_episodes, seed, obs_transform)
        return float(np.mean([r.success for _, _, r in episodes]))

    # ----------------------------------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        """The runner's part of a checkpoint (taken between rollouts; reads the envs, changes nothing)."""
        state: dict[str, Any] = {
            "steps": self.slots.t,
            "episodes_done": self.slots.episodes_done,
            "pending": sorted(self.order.pending.items()),
            "released": list(self._released),
            "last_finish": self._last_finish,
            "warned": self._warned,
            "episodes": None,
        }
        if self._live:
            state["episodes"] = {
                "obs": self.slots.obs.copy(),
                "traces": copy.deepcopy(self.slots.traces),
                "envs": [self.envs.get_state(i) for i in range(self.n_envs)],
            }
        return state

    def load_state_dict(self, state: dict[str, Any]) -> bool:
        """Restore :meth:`state_dict`.

        Returns:
            False when episodes were in progress but some env's state could not be saved: they are
            restarted (fresh seeded resets at the next rollout; the caller should record it); else True.
        """
        self.slots.t, self.slots.episodes_done = int(state["steps"]), int(state["episodes_done"])
        self.order.pending = {tuple(k): r for k, r in state["pending"]}
        self._released = list(state["released"])
        self._last_finish, self._warned = int(state["last_finish"]), bool(state["warned"])
        eps = state["episodes"]
        self._live = False
        if eps is None:
            return True
        traces: list[EpisodeTrace | None] = copy.deepcopy(eps["traces"])
        if any(s is None for s in eps["envs"]):
            frontier: Key | None = min(((tr.start, i) for i, tr in enumerate(traces) if tr), default=None)
            self.order.cut(frontier)
            return False
        for i, s in enumerate(eps["envs"]):
            self.envs.set_state(i, s)
        self.slots.obs[:] = eps["obs"]
        self.slots.traces = traces
        self._live = True
        return True

    def close(self) -> None:
        self.envs.close()
        if self._eval is not None:
            self._eval.envs.close()
