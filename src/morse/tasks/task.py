"""The user's side of MORSE: a :class:`Task` names an environment, dense heuristic terms and a success test.

The library adds the task component itself: ``R_task = 1`` on the last step of a successful episode, else 0.
The reward vector is ``R = (R_task, R_h1, ..., R_hn)``; weights are named ``"task"`` plus the term names.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from morse.tasks.vec_env import VecEnv

TermFn = Callable[[np.ndarray, Any, np.ndarray, dict], float]
TermSpec = TermFn | str

#: A term spec that reads the env's own reward of the step (the second value of ``env.step``), e.g.
#: ``terms={"env": morse.ENV_REWARD, ...}``; :class:`~morse.integrations.gymnasium.ShapedReward` reports the
#: same value under this key of its ``info``.
ENV_REWARD = "morse_env_reward"


class TaskError(ValueError):
    """A task definition or a value it produced is invalid; the message names the culprit."""


@dataclass
class Episode:
    """One finished episode, as the success criterion sees it.

    Attributes:
        obs: Observation before each step, shape ``[L, *obs_shape]``.
        actions: Action at each step, shape ``[L, *act_shape]``.
        next_obs: Observation after the last step, shape ``obs_shape``.
        infos: The step's ``info`` dict for each step (length ``L``).
        terms: Per-step values of each heuristic term, name -> ``[L]``.
        terminated: The environment terminated it (e.g. the pole fell).
        truncated: It hit the time limit.
        index: Running episode number within the run (for error messages).
    """

    obs: np.ndarray
    actions: np.ndarray
    next_obs: np.ndarray
    infos: list[dict]
    terms: dict[str, np.ndarray]
    terminated: bool
    truncated: bool
    index: int = 0

    @property
    def length(self) -> int:
        return len(self.infos)


@dataclass
class Task:
    """A multi-objective task, declared in one of two ways:

    * ``make_env`` (one Gymnasium env), ``terms`` as functions or info keys and ``success`` as a function:
      the library steps ``N`` envs and computes both (:class:`morse.inner.gym_vec_env.GymVecEnv`);
    * ``make_vec_env`` (a :class:`morse.tasks.vec_env.VecEnv` of ``N`` envs on a device) that computes the
      terms and success itself, batched; ``terms`` then only names its columns and ``success`` stays None.

    Args:
        name: Identifier used in run directories and logs.
        make_env: Builds one Gymnasium environment (called once per parallel env).
        terms: Heuristic term name -> ``fn(obs, action, next_obs, info) -> float`` or a key of ``info``;
            with ``make_vec_env``, the names of the VecEnv's term columns, in order.
        success: ``fn(episode) -> bool``, judged on the whole episode (``make_env`` tasks only).
        bounds: ``(lo, hi)`` box of every weight; ``(-1, 1)`` is the paper's "hard" setting.
        oracle: Optional hand-tuned weights (term name -> weight, optionally ``"task"``) for the Oracle
            baseline; missing names get 0.
        description: One line for the CLI and the README.
        defaults: Per-task training defaults (e.g. ``{"grad_every": 5, "explore_every": 25}``).
        make_vec_env: ``(num_envs, seed, device) -> VecEnv``, instead of ``make_env``.
    """

    name: str
    make_env: Callable[[], Any] | None = None
    terms: Mapping[str, TermSpec] | Sequence[str] = ()
    success: Callable[[Episode], Any] | None = None
    bounds: tuple[float, float] = (0.0, 1.0)
    oracle: Mapping[str, float] | None = None
    description: str = ""
    defaults: dict[str, Any] = field(default_factory=dict)
    make_vec_env: Callable[[int, int, str], VecEnv] | None = None

    def __post_init__(self) -> None:
        if (self.make_env is None) == (self.make_vec_env is None):
            got = "both" if self.make_env is not None else "neither"
            raise TaskError(
                f"task {self.name!r}: declare exactly one of make_env (a Gymnasium env) and make_vec_env "
                f"(a VecEnv of N envs), got {got}"
            )
        if self.make_vec_env is not None:
            self._check_vec_env()
        else:
            self._check_gym_env()
        lo, hi = self.bounds
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise TaskError(f"task {self.name!r}: bounds must satisfy lo < hi, got {self.bounds}")
        if self.oracle is not None:
            unknown = sorted(set(self.oracle) - set(self.weight_names))
            if unknown:
                raise TaskError(
                    f"task {self.name!r}: oracle names {unknown} are not terms; "
                    f"valid names: {self.weight_names}"
                )

    def _check_vec_env(self) -> None:
        """``make_vec_env`` callable, ``terms`` a sequence of distinct names, no ``success`` function."""
        if not callable(self.make_vec_env):
            raise TaskError(
                f"task {self.name!r}: make_vec_env must be callable, got {type(self.make_vec_env).__name__}"
            )
        if isinstance(self.terms, (str, Mapping)) or not all(isinstance(n, str) for n in self.terms):
            raise TaskError(
                f"task {self.name!r}: with make_vec_env, terms names the VecEnv's term columns: a sequence "
                f"of strings, got {self.terms!r}"
            )
        self.terms = tuple(self.terms)
        if not self.terms:
            raise TaskError(f"task {self.name!r}: needs at least one heuristic term")
        if len(set(self.terms)) != len(self.terms) or "task" in self.terms:
            raise TaskError(
                f"task {self.name!r}: term names must be distinct and not 'task' (reserved for the success "
                f"component), got {list(self.terms)}"
            )
        if self.success is not None:
            raise TaskError(
                f"task {self.name!r}: with make_vec_env the VecEnv judges success (VecStep.success); "
                f"leave success unset"
            )

    def _check_gym_env(self) -> None:
        """``make_env`` and ``success`` callable, ``terms`` a mapping of functions or info keys."""
        if not callable(self.make_env):
            raise TaskError(
                f"task {self.name!r}: make_env must be callable, got {type(self.make_env).__name__}"
            )
        if not self.terms:
            raise TaskError(f"task {self.name!r}: needs at least one heuristic term")
        if not isinstance(self.terms, Mapping):
            raise TaskError(
                f"task {self.name!r}: terms must map each name to a function or an info key, "
                f"got {type(self.terms).__name__}"
            )
        for tname, spec in self.terms.items():
            if tname == "task":
                raise TaskError(
                    f"task {self.name!r}: 'task' is reserved for the success component; rename that term"
                )
            if not (callable(spec) or isinstance(spec, str)):
                raise TaskError(
                    f"task {self.name!r}: term {tname!r} must be a callable or an info key, "
                    f"got {type(spec).__name__}"
                )
        if not callable(self.success):
            raise TaskError(f"task {self.name!r}: success must be callable")

    @property
    def term_names(self) -> list[str]:
        return list(self.terms)

    @property
    def weight_names(self) -> list[str]:
        """``["task", *term_names]``: the K = n + 1 reward components, in storage order."""
        return ["task", *self.terms]

    def weight_vector(self, weights: Mapping[str, float], what: str = "weights") -> np.ndarray:
        """A ``{name: value}`` mapping as a ``[K]`` vector (missing names -> 0), checked against the bounds.

        Raises:
            TaskError: For unknown names, non-finite values or values outside the bounds.
        """
        unknown = sorted(set(weights) - set(self.weight_names))
        if unknown:
            raise TaskError(f"{what}: unknown names {unknown}; valid names: {self.weight_names}")
        vec = np.array([float(weights.get(n, 0.0)) for n in self.weight_names])
        lo, hi = self.bounds
        bad = [
            n for n, v in zip(self.weight_names, vec, strict=True) if not (np.isfinite(v) and lo <= v <= hi)
        ]
        if bad:
            raise TaskError(f"{what}: {bad} outside the task's bounds [{lo}, {hi}] (or not finite)")
        return vec

    def with_bounds(self, bounds: Sequence[float]) -> Task:
        """A copy with another weight box (e.g. a difficulty level)."""
        return dataclasses.replace(
            self, bounds=(float(bounds[0]), float(bounds[1])), defaults=dict(self.defaults)
        )

    @classmethod
    def from_mo_gymnasium(
        cls,
        env_id: str,
        success: Callable[[Episode], Any],
        max_episode_steps: int | None = None,
        names: Sequence[str] | None = None,
        oracle: Mapping[str, float] | None = None,
        *,
        bonus: str = "split",
        **make_kwargs: Any,
    ) -> Task:
        """A task whose terms are the vector reward's components of an MO-Gymnasium env (``morse-rl[mo]``).

        See :func:`morse.tasks.mo_gymnasium.task_from_mo_gymnasium` (names, the shared
        healthy/contact bonus of the MuJoCo envs, ``bonus="split"`` / ``"keep"``).
        """
        from morse.tasks.mo_gymnasium import task_from_mo_gymnasium  # lazy: mo-gymnasium is an extra

        return task_from_mo_gymnasium(
            env_id, success, max_episode_steps, names, oracle, bonus=bonus, **make_kwargs
        )


def evaluate_term(
    name: str,
    spec: TermSpec,
    obs: np.ndarray,
    action: Any,
    next_obs: np.ndarray,
    info: dict,
    where: str,
    env_reward: Any = None,
) -> float:
    """Value of one heuristic term at one step, validated.

    Args:
        where: Location for error messages, e.g. ``"env 3, step 41, episode 7"``.
        env_reward: The env's own reward of the step: the value of a term whose spec is :data:`ENV_REWARD`.

    Raises:
        TaskError: Missing info key, a term that raises, or a value that is not a finite scalar.
    """
    if spec == ENV_REWARD and env_reward is not None:
        raw = env_reward
    elif isinstance(spec, str):
        if spec not in info:
            raise TaskError(f"term {name!r}: info key {spec!r} missing at {where}; info has {sorted(info)}")
        raw = info[spec]
    else:
        try:
            raw = spec(obs, action, next_obs, info)
        except Exception as exc:
            raise TaskError(f"term {name!r} raised {type(exc).__name__}: {exc} at {where}") from exc
    if isinstance(raw, (float, int, np.floating, np.integer)) and not isinstance(raw, bool):
        value = float(raw)  # fast path: the common case in the rollout loop
    else:
        try:
            arr = np.asarray(raw, dtype=np.float64)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.size != 1:
            raise TaskError(f"term {name!r} returned a non-scalar {raw!r} at {where}")
        value = float(arr.reshape(()))
    if not math.isfinite(value):
        raise TaskError(f"term {name!r} returned {value} at {where}")
    return value


def judge_success(task: Task, episode: Episode) -> bool:
    """``bool(task.success(episode))``, with errors that name the episode."""
    try:
        return bool(task.success(episode))
    except Exception as exc:
        raise TaskError(
            f"success function of task {task.name!r} raised {type(exc).__name__}: {exc} "
            f"on episode {episode.index} (length {episode.length})"
        ) from exc
