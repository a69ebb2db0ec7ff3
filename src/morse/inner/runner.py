"""Steps the task's environments, computes every heuristic term, judges success, fills a RolloutBatch.

Every epoch starts from freshly reset environments seeded from ``(seed, epoch, env index)``; episodes still
running when the rollout ends are cut (bootstrapped by the critic, not judged). This costs at most one
partial episode per env per epoch and makes the state at an epoch boundary fully determined by the seeds and
the networks: a checkpoint there resumes bit for bit with no simulator state to save.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from morse.inner.stepper import GymVectorEnvs, LocalEnvs, make_envs
from morse.inner.storage import EpisodeRecord, RolloutBatch
from morse.tasks.task import Episode, Task, TaskError, evaluate_term, judge_success

Policy = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
ObsTransform = Callable[[np.ndarray, bool], np.ndarray]


def _env_seed(seed: int, epoch: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, epoch, index]).generate_state(1)[0])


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


class _Trace:
    """Per-env buffers of the episode in progress."""

    def __init__(self, names: list[str]) -> None:
        self.obs: list[np.ndarray] = []
        self.actions: list[Any] = []
        self.infos: list[dict] = []
        self.terms: dict[str, list[float]] = {n: [] for n in names}


class TaskRunner:
    """``N`` environments of one task, stepped together.

    Args:
        task: The task.
        n_envs: Parallel environments.
        seed: Base seed of the environments' resets.
        persistent: Carry episodes across epochs (needed when episodes are longer than a rollout, e.g.
            standard 1000-step MuJoCo). The simulator state is then not in the checkpoint: a resumed run
            restarts its episodes, so resume is exact only with ``persistent=False`` (the default).
        env_workers: 0 steps every env in this process; 1 steps the second half in a worker process
            (:mod:`morse.inner.stepper`; same results, less wall time when a core is free).
        env_backend: ``"local"``, ``"gym-sync"`` or ``"gym-async"`` (:func:`morse.inner.stepper.make_envs`).
    """

    def __init__(
        self,
        task: Task,
        n_envs: int,
        seed: int,
        persistent: bool = False,
        env_workers: int = 0,
        env_backend: str = "local",
    ) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.task, self.n_envs, self.seed = task, n_envs, seed
        self.envs = make_envs(task.make_env, n_envs, task.name, env_workers, env_backend)
        try:
            check_spaces(task, self.envs)
        except TaskError:
            self.envs.close()
            raise
        self.obs_dim = int(np.prod(self.envs.observation_space.shape))
        self.action_space = self.envs.action_space
        self.discrete = isinstance(self.action_space, gym.spaces.Discrete)
        self.names = task.term_names
        self.episodes_done = 0
        self.persistent = persistent
        self._carry: tuple[np.ndarray, list[_Trace]] | None = None

    def _obs(self, obs: Any, i: int, step: int) -> np.ndarray:
        """Flattened float32 observation; NaN/inf stops the run with the env and the step."""
        arr = np.asarray(obs, dtype=np.float32).reshape(-1)
        if not np.isfinite(arr).all():
            raise TaskError(
                f"task {self.task.name!r}: non-finite observation from env {i} at step {step}: "
                f"{arr.tolist()[:8]}"
            )
        return arr

    def _env_actions(self, a: np.ndarray) -> Any:
        """Actions as the envs take them: ints (Discrete), or clipped to the box once for all envs (Box)."""
        if self.discrete:
            return [int(x) for x in a]
        return np.clip(a, self.action_space.low, self.action_space.high)

    def close(self) -> None:
        self.envs.close()

    @torch.no_grad()
    def collect(
        self, policy: Policy, n_steps: int, epoch: int, obs_transform: ObsTransform | None = None
    ) -> tuple[RolloutBatch, list[EpisodeRecord]]:
        """Run ``n_steps`` steps in every env from fresh resets (persistent: from where the last call ended).

        Args:
            policy: ``obs [N, obs_dim] -> (actions, logp [N])``, on policy-space observations.
            n_steps: T.
            epoch: Seeds this epoch's resets.
            obs_transform: ``(raw [N, obs_dim], update) -> policy-space obs`` (e.g. running normalisation,
                updated at every step); the batch stores its output, terms and success see raw observations.

        Returns:
            The batch and the records of the episodes that finished.
        """
        n, k = self.n_envs, len(self.names) + 1
        if self.persistent and self._carry is not None:
            obs, traces = self._carry
        else:
            obs = np.stack(
                [
                    self._obs(self.envs.reset(i, seed=_env_seed(self.seed, epoch, i))[0], i, 0)
                    for i in range(n)
                ]
            )
            traces = [_Trace(self.names) for _ in range(n)]
        buf_obs = np.zeros((n_steps, n, self.obs_dim), dtype=np.float32)
        buf_rew = np.zeros((n_steps, n, k), dtype=np.float32)
        buf_done = np.zeros((n_steps, n), dtype=np.float32)
        acts, logps = [], []
        records: list[EpisodeRecord] = []
        for t in range(n_steps):
            pobs = obs if obs_transform is None else obs_transform(obs, True)
            buf_obs[t] = pobs
            a_t, logp_t = policy(torch.as_tensor(pobs))
            acts.append(a_t)
            logps.append(logp_t)
            a_np = self._env_actions(a_t.numpy())
            results = self.envs.step(a_np)
            for i in range(n):
                tr = traces[i]
                act = a_np[i]
                nxt, _, terminated, truncated, info = results[i]
                nxt = self._obs(nxt, i, t)
                where = f"env {i}, step {t} of epoch {epoch}, episode {self.episodes_done}"
                for j, name in enumerate(self.names):
                    v = evaluate_term(name, self.task.terms[name], obs[i], act, nxt, info, where)
                    buf_rew[t, i, j + 1] = v
                    tr.terms[name].append(v)
                tr.obs.append(obs[i])
                tr.actions.append(act)
                tr.infos.append(info)
                if terminated or truncated:
                    ep = Episode(
                        np.asarray(tr.obs),
                        np.asarray(tr.actions),
                        nxt,
                        tr.infos,
                        {m: np.asarray(v) for m, v in tr.terms.items()},
                        bool(terminated),
                        bool(truncated),
                        self.episodes_done,
                    )
                    ok = judge_success(self.task, ep)
                    self.episodes_done += 1
                    buf_rew[t, i, 0] = float(ok)
                    buf_done[t, i] = 1.0
                    records.append(
                        EpisodeRecord(ok, ep.length, {m: float(v.sum()) for m, v in ep.terms.items()})
                    )
                    traces[i] = _Trace(self.names)
                    nxt = self._obs(self.envs.reset(i)[0], i, t)
                obs[i] = nxt
        if self.persistent:
            self._carry = (obs, traces)
        batch = RolloutBatch(
            obs=torch.as_tensor(buf_obs),
            actions=torch.stack(acts),
            logp=torch.stack(logps),
            rewards=torch.as_tensor(buf_rew),
            dones=torch.as_tensor(buf_done),
            last_obs=torch.as_tensor(obs if obs_transform is None else obs_transform(obs, False)),
        )
        return batch, records

    @torch.no_grad()
    def evaluate(
        self, policy: Policy, n_episodes: int, seed: int, obs_transform: ObsTransform | None = None
    ) -> float:
        """Success rate over the first ``n_episodes`` episodes that finish (fresh resets from ``seed``).

        ``obs_transform`` is applied without updating its statistics.
        """
        frozen = None if obs_transform is None else (lambda o, _u: obs_transform(o, False))
        successes: list[bool] = []
        epoch = 10**6 + seed
        persistent, self.persistent = self.persistent, False  # evaluation always starts fresh episodes
        try:
            while len(successes) < n_episodes:
                steps = int(self.task.defaults.get("episode_steps", 1000))
                _, recs = self.collect(policy, steps, epoch, frozen)
                successes.extend(r.success for r in recs)
                epoch += 1
                if not recs:
                    raise TaskError(
                        f"task {self.task.name!r}: no episode finished within {steps} steps during "
                        f"evaluation; set Task.defaults['episode_steps']"
                    )
        finally:
            self.persistent = persistent
            self._carry = None  # the envs were reset: training episodes restart
        return float(np.mean(successes[:n_episodes]))
