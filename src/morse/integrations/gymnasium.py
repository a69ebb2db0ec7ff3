"""``ShapedReward``: a task's shaped reward ``w · R`` as a plain Gymnasium wrapper.

Stage 2 of the paper's two-stage pipeline (App. "Applying MORSE to real-world robotic training"): MORSE finds
the weights, then any Gymnasium learner (SB3, CleanRL, ...) trains on

    r_t = sum_k w_k * term_k(s_t, a_t, s_{t+1}, info_t) + w_task * 1[episode successful]   (last step only)

computed exactly as :class:`morse.inner.runner.TaskRunner` computes the reward components it trains on: the
terms see flattened float32 observations and the action as applied (clipped to a Box, an ``int`` for
Discrete); success is :func:`morse.tasks.task.judge_success` on an :class:`~morse.tasks.task.Episode` built
from the episode's observations, actions, infos and terms, and fires on the step that terminates or
truncates the episode.

Wrap the env exactly as ``task.make_env()`` builds it (its ``TimeLimit`` inside this wrapper): the success
test needs to see the episode end.

Example::

    import morse
    from stable_baselines3 import PPO

    task = morse.make_task("pendulum-mo")
    env = morse.ShapedReward(task.make_env(), task, task.oracle)
    PPO("MlpPolicy", env).learn(100_000)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from morse.tasks.task import Episode, Task, TaskError, evaluate_term, judge_success


def _flat(obs: Any) -> np.ndarray:
    """The observation as the runner hands it to terms and success: flattened float32."""
    return np.asarray(obs, dtype=np.float32).reshape(-1)


def weights_by_name(task: Task, weights: Mapping[str, float]) -> dict[str, float]:
    """``weights`` checked against the task's weight names (``"task"`` + term names); missing names -> 0.

    Unlike :meth:`morse.tasks.task.Task.weight_vector` the task's bounds are not enforced: they bound the
    search of MORSE, not what a user may train on.

    Raises:
        TaskError: ``weights`` is not a mapping, names an unknown component, or holds a non-finite value.
    """
    if not isinstance(weights, Mapping):
        raise TaskError(
            f"ShapedReward for task {task.name!r}: weights must be a mapping name -> value, got "
            f"{type(weights).__name__}; valid names: {task.weight_names}"
        )
    unknown = sorted(set(weights) - set(task.weight_names))
    if unknown:
        raise TaskError(
            f"ShapedReward for task {task.name!r}: unknown weight names {unknown}; "
            f"valid names: {task.weight_names}"
        )
    out: dict[str, float] = {}
    for name in task.weight_names:
        try:
            value = float(weights.get(name, 0.0))
        except (TypeError, ValueError) as exc:
            raise TaskError(
                f"ShapedReward for task {task.name!r}: weight {name!r} is not a number: {weights[name]!r}"
            ) from exc
        if not math.isfinite(value):
            raise TaskError(f"ShapedReward for task {task.name!r}: weight {name!r} is {value}")
        out[name] = value
    return out


class ShapedReward(gym.Wrapper):
    """Replaces the env's reward with the task's shaped reward ``sum_k w_k(s_t) R_k``.

    Args:
        env: One environment of the task, as ``task.make_env()`` builds it.
        task: The :class:`~morse.tasks.task.Task` whose terms and success test define the reward.
        weights: Weights by name (``"task"`` and term names, see ``task.weight_names``); missing names get
            0. E.g. ``task.oracle``, or a run's weights from ``morse.load_weights(path)``: when those are
            state-dependent, ``w(s_t)`` is evaluated at each step's observation, as the trainer does.

    The ``info`` of every step gains ``"morse_terms"`` (term name -> value at this step); the step that ends
    an episode also gains ``"morse_success"`` (bool). The env's own reward is kept as ``"morse_env_reward"``.

    Raises:
        TaskError: Bad weights (unknown names, non-finite values), or a term / success function that fails
            (the message names the term and the step).
    """

    def __init__(self, env: gym.Env, task: Task, weights: Mapping[str, float]) -> None:
        super().__init__(env)
        if not isinstance(task, Task):
            raise TaskError(f"ShapedReward: task must be a morse.Task, got {type(task).__name__}")
        self.task = task
        self.weights = weights_by_name(task, weights)
        self._term_weights = [(n, task.terms[n], self.weights[n]) for n in task.term_names]
        # State-dependent weights (an exported run, morse.load_weights): w(s_t) at the step's observation,
        # as the trainer shapes the reward; constant weights otherwise.
        self._at = getattr(weights, "at", None) if getattr(weights, "state_dependent", False) else None
        self._box = isinstance(env.action_space, gym.spaces.Box)
        self._discrete = isinstance(env.action_space, gym.spaces.Discrete)
        self.episodes_done = 0
        self._obs: np.ndarray | None = None
        self._reset_trace()

    def _reset_trace(self) -> None:
        self._trace_obs: list[np.ndarray] = []
        self._trace_actions: list[Any] = []
        self._trace_infos: list[dict] = []
        self._trace_terms: dict[str, list[float]] = {n: [] for n in self.task.term_names}

    def _applied(self, action: Any) -> Any:
        """The action as the runner applies it: clipped to a Box, an ``int`` for Discrete."""
        if self._box:
            space = self.env.action_space
            return np.clip(np.asarray(action, dtype=space.dtype), space.low, space.high)
        if self._discrete:
            return int(np.asarray(action).reshape(()))
        return action

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs = _flat(obs)
        self._reset_trace()
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise TaskError(f"ShapedReward for task {self.task.name!r}: step() called before reset()")
        act = self._applied(action)
        nxt, env_reward, terminated, truncated, info = self.env.step(act)
        nxt_flat = _flat(nxt)
        where = f"step {len(self._trace_infos)} of episode {self.episodes_done} (ShapedReward)"
        terms: dict[str, float] = {}
        reward = 0.0
        w_obs = None if self._at is None else np.asarray(self._at(self._obs), dtype=np.float64)  # [K]
        for j, (name, spec, w) in enumerate(self._term_weights):
            v = evaluate_term(name, spec, self._obs, act, nxt_flat, info, where, env_reward)
            terms[name] = v
            self._trace_terms[name].append(v)
            reward += (w if w_obs is None else float(w_obs[j + 1])) * v
        self._trace_obs.append(self._obs)
        self._trace_actions.append(act)
        self._trace_infos.append(info)
        out_info = dict(info)
        out_info["morse_terms"] = terms
        out_info["morse_env_reward"] = float(env_reward)
        if terminated or truncated:
            episode = Episode(
                np.asarray(self._trace_obs),
                np.asarray(self._trace_actions),
                nxt_flat,
                self._trace_infos,
                {m: np.asarray(v) for m, v in self._trace_terms.items()},
                bool(terminated),
                bool(truncated),
                self.episodes_done,
            )
            ok = judge_success(self.task, episode)
            self.episodes_done += 1
            reward += (self.weights["task"] if w_obs is None else float(w_obs[0])) * float(ok)
            out_info["morse_success"] = ok
            self._reset_trace()
            self._obs = None  # the episode is over: the next step needs a reset
        else:
            self._obs = nxt_flat
        return nxt, reward, terminated, truncated, out_info
