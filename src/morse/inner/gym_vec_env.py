"""The Gymnasium path as a :class:`~morse.tasks.vec_env.VecEnv`: ``N`` Gymnasium envs of a task, its term
functions evaluated at every step and its success function judged on every whole episode.

The envs are stepped by :mod:`morse.inner.stepper` (in this process, with batched MuJoCo where it applies,
half in a worker process, or in Gymnasium's vector envs). Each env keeps the trace of its episode in
progress (observations, actions, infos, term values) so that ``Task.success`` sees the whole
:class:`~morse.tasks.task.Episode`; an env whose episode ends is reset at once without a seed (its own RNG
goes on). The arithmetic is the one the runner did before it talked to VecEnvs: the same float64 term values
(stored float32 in the rollout), the same NumPy sums, the same calls to every env in the same order.
Observations and results cross to the device once per step; actions come back once.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from morse.inner.episodes import EpisodeTrace
from morse.inner.stepper import GymVectorEnvs, LocalEnvs, make_envs
from morse.tasks.task import Episode, Task, TaskError, evaluate_term, judge_success
from morse.tasks.vec_env import VecEnv, VecStep


def check_spaces(task: Task, env: gym.Env | LocalEnvs | GymVectorEnvs | VecEnv) -> None:
    """Refuse spaces the learners cannot handle, naming the task and the space."""
    obs_space = getattr(env, "observation_space", None)
    if obs_space is not None and not isinstance(obs_space, gym.spaces.Box):
        raise TaskError(
            f"task {task.name!r}: observation space {obs_space} is not a Box; "
            f"wrap the env (e.g. gymnasium.wrappers.FlattenObservation)"
        )
    act_space = env.action_space
    if not isinstance(act_space, (gym.spaces.Discrete, gym.spaces.Box)):
        raise TaskError(f"task {task.name!r}: action space {act_space} is neither Discrete nor Box")
    if isinstance(act_space, gym.spaces.Box) and len(act_space.shape) != 1:
        raise TaskError(f"task {task.name!r}: Box action space must be 1-D, got shape {act_space.shape}")


class GymVecEnv(VecEnv):
    """``num_envs`` Gymnasium envs of ``task`` behind the VecEnv contract.

    Args:
        task: A task with ``make_env`` (its terms and success are evaluated here).
        num_envs: ``N``.
        workers: 0 or 1 worker process (:func:`morse.inner.stepper.make_envs`).
        backend: ``"local"``, ``"gym-sync"`` or ``"gym-async"``.
        device: Where observations and results are handed over.
        label: Prefix of the step in error messages (e.g. ``"evaluation "``).

    Raises:
        TaskError: ``make_env`` fails, or its spaces are not Box observations and Box / Discrete actions.
    """

    def __init__(
        self,
        task: Task,
        num_envs: int,
        workers: int = 0,
        backend: str = "local",
        device: torch.device | str = "cpu",
        label: str = "",
    ) -> None:
        self.task, self.label = task, label
        self.envs = make_envs(task.make_env, num_envs, task.name, workers, backend)
        try:
            check_spaces(task, self.envs)
        except TaskError:
            self.envs.close()
            raise
        self.num_envs = num_envs
        self.obs_dim = int(np.prod(self.envs.observation_space.shape))
        self.action_space = self.envs.action_space
        self.device = torch.device(device)
        self.max_episode_steps = self.envs.max_episode_steps
        self.term_names = tuple(task.term_names)
        self.discrete = isinstance(self.action_space, gym.spaces.Discrete)
        self.obs = [np.zeros(self.obs_dim, dtype=np.float32) for _ in range(num_envs)]
        self.traces: list[EpisodeTrace | None] = [None] * num_envs
        self.t = 0  # steps taken by every env (for error messages)
        self.episodes_done = 0

    # ----------------------------------------------------------------------------------------- resets
    def check_obs(self, obs: Any, i: int, where: str) -> np.ndarray:
        """Flattened float32 observation (a copy: envs may reuse their buffers); NaN/inf stops the run with
        the env and the step."""
        arr = np.array(obs, dtype=np.float32).reshape(-1)
        if not np.isfinite(arr).all():
            raise TaskError(
                f"task {self.task.name!r}: non-finite observation from env {i} at {where}: {arr.tolist()[:8]}"
            )
        return arr

    def _open(self) -> EpisodeTrace:
        return EpisodeTrace(self.t, terms={n: [] for n in self.term_names})

    def _to_device(self, a: np.ndarray) -> torch.Tensor:
        t = torch.from_numpy(a)
        return t if self.device.type == "cpu" else t.to(self.device)

    def reset(self, seeds: Sequence[int], env_ids: Sequence[int] | None = None) -> torch.Tensor:
        ids = range(self.num_envs) if env_ids is None else env_ids
        for i, seed in zip(ids, seeds, strict=True):
            self.obs[i] = self.check_obs(
                self.envs.reset(i, seed=seed)[0], i, f"the reset before {self._at()}"
            )
            self.traces[i] = self._open()
        return self._to_device(np.stack(self.obs))

    def _at(self) -> str:
        return f"{self.label}step {self.t}"

    # ----------------------------------------------------------------------------------------- stepping
    def env_actions(self, a: np.ndarray) -> Any:
        """Actions as the envs take them: ints (Discrete), or clipped to the box once for all envs (Box)."""
        if self.discrete:
            return [int(x) for x in a]
        return np.clip(a, self.action_space.low, self.action_space.high)

    def step(self, actions: torch.Tensor) -> VecStep:
        n, k1 = self.num_envs, len(self.term_names)
        a_env = self.env_actions(actions.detach().cpu().numpy())
        results = self.envs.step(a_env)
        where = self._at()
        final, terms = [], []
        flags = np.zeros((3, n), dtype=bool)  # terminated, truncated, success
        length, term_sums = np.zeros(n, dtype=np.int64), np.zeros((n, k1), dtype=np.float64)
        for i, (nxt, reward, terminated, truncated, info) in enumerate(results):
            nxt = self.check_obs(nxt, i, where)
            final.append(nxt)
            tr = self.traces[i]
            if tr is None:
                terms.append([0.0] * k1)
            else:
                terms.append(self._record(i, tr, a_env[i], nxt, info, where, reward))
            if terminated or truncated:
                flags[0, i], flags[1, i] = bool(terminated), bool(truncated) and not terminated
                if tr is not None:
                    flags[2, i], length[i], term_sums[i] = self._close(
                        tr, nxt, bool(terminated), bool(truncated)
                    )
                nxt = self.check_obs(self.envs.reset(i)[0], i, where)
                self.traces[i] = self._open()
            self.obs[i] = nxt
        self.t += 1
        dev = self._to_device
        return VecStep(
            obs=dev(np.stack(self.obs)), final_obs=dev(np.stack(final)),
            terms=dev(np.array(terms, np.float32)), terminated=dev(flags[0]), truncated=dev(flags[1]),
            success=dev(flags[2]), length=dev(length), term_sums=dev(term_sums),
        )  # fmt: skip

    def _record(
        self, i: int, tr: EpisodeTrace, act: Any, nxt: np.ndarray, info: dict, where: str, reward: Any
    ) -> list[float]:
        """Env ``i``'s step into its trace (``reward``: the env's own); returns its term values (float64,
        in term order)."""
        at = f"env {i}, {where}, episode {self.episodes_done}"
        values = []
        for name in self.term_names:
            v = evaluate_term(name, self.task.terms[name], self.obs[i], act, nxt, info, at, reward)
            values.append(v)
            tr.terms[name].append(v)
        tr.obs.append(self.obs[i])
        tr.actions.append(act)
        tr.infos.append(info)
        return values

    def _close(
        self, tr: EpisodeTrace, nxt: np.ndarray, terminated: bool, truncated: bool
    ) -> tuple[bool, int, list[float]]:
        """Judge the finished episode of ``tr``: ``(success, length, per-term sums)``."""
        terms = {m: np.asarray(v) for m, v in tr.terms.items()}
        ep = Episode(
            np.asarray(tr.obs), np.asarray(tr.actions), nxt, tr.infos, terms, terminated, truncated,
            self.episodes_done,
        )  # fmt: skip
        ok = judge_success(self.task, ep)
        self.episodes_done += 1
        return ok, ep.length, [float(terms[m].sum()) for m in self.term_names]

    # ----------------------------------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any] | None:
        """Observations, traces and every env's mid-episode state (:mod:`morse.inner.env_state`); None when
        some env cannot be saved."""
        envs = [self.envs.get_state(i) for i in range(self.num_envs)]
        if any(s is None for s in envs):
            return None
        return {
            "obs": np.stack(self.obs),
            "traces": copy.deepcopy(self.traces),
            "envs": envs,
            "t": self.t,
            "episodes_done": self.episodes_done,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for i, s in enumerate(state["envs"]):
            self.envs.set_state(i, s)
        self.obs = [np.array(o, dtype=np.float32) for o in state["obs"]]
        self.traces = copy.deepcopy(state["traces"])
        self.t, self.episodes_done = int(state["t"]), int(state["episodes_done"])

    def close(self) -> None:
        self.envs.close()
