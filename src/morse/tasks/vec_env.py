"""The env contract of MORSE: ``N`` environments stepped together as torch tensors on one device.

A task either declares ``make_env`` (one Gymnasium env; the library steps ``N`` of them, computes the terms
and judges success: :class:`morse.inner.gym_vec_env.GymVecEnv`) or ``make_vec_env(num_envs, seed, device)``
returning a :class:`VecEnv` that does all of it itself, batched on its device (a GPU simulator, a physics
model written in torch). The runner, the learners and the hypergradient only ever talk to a VecEnv, so with
a device-resident env a rollout never leaves the device.

The contract follows rsl-rl's ``VecEnv`` (attributes documented on the class, ``step`` on a batch of
actions, automatic resets) with two differences MORSE needs: the step reports the heuristic terms one by one
(``[N, K-1]``, never their weighted sum; the library adds ``R_task``) and the success of the episodes that
ended, and ``reset`` takes one seed per env, so that evaluation can run exactly ``n`` fresh, reproducible
episodes.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import torch


@dataclass
class VecStep:
    """What one :meth:`VecEnv.step` of ``N`` envs produced (every tensor on the env's device).

    Attributes:
        obs: Observation after the step, ``[N, D]`` float32; where an episode ended, the first observation of
            the env's next episode (automatic reset).
        final_obs: Observation the step reached before any reset, ``[N, D]`` float32 (where no episode
            ended it equals ``obs``); the critic bootstraps time-limit truncations from it.
        terms: Heuristic term values of the step, ``[N, K-1]``, in :attr:`VecEnv.term_names` order.
        terminated: The episode reached a terminal state, ``[N]`` bool.
        truncated: The episode hit its time limit (or was cut) without terminating, ``[N]`` bool.
        success: Success of the episode that ended at this step, ``[N]`` bool (read where it ended).
        length: Steps of the episode that ended at this step, ``[N]`` int64 (read where it ended).
        term_sums: Per-term sums over that episode, ``[N, K-1]`` float64 (read where it ended; for logs).
    """

    obs: torch.Tensor
    final_obs: torch.Tensor
    terms: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    success: torch.Tensor
    length: torch.Tensor
    term_sums: torch.Tensor

    @property
    def done(self) -> torch.Tensor:
        """An episode ended at this step (terminated or truncated), ``[N]`` bool."""
        return self.terminated | self.truncated


class VecEnv(ABC):
    """``N`` environments of one task, stepped together on :attr:`device`, with automatic resets.

    Implementations set the attributes below in their constructor. Every tensor a VecEnv returns must be
    new (not a buffer the env updates in place later): the runner keeps a rollout's tensors until its end
    (clone a reused buffer when returning it).
    """

    num_envs: int
    """``N``: environments stepped together."""

    obs_dim: int
    """``D``: size of a (flat, float32) observation."""

    action_space: gym.spaces.Box | gym.spaces.Discrete
    """One env's action space: ``Box`` (1-D; actions ``[N, A]`` float) or ``Discrete`` (actions ``[N]``)."""

    device: torch.device
    """Where observations, actions and rewards live."""

    max_episode_steps: int | None
    """The longest an episode can last (its time limit), None if unknown."""

    term_names: tuple[str, ...]
    """The heuristic terms, in the column order of :attr:`VecStep.terms` (the task's ``terms``)."""

    @abstractmethod
    def reset(self, seeds: Sequence[int], env_ids: Sequence[int] | None = None) -> torch.Tensor:
        """Start a fresh episode in envs ``env_ids`` (default: all), the ``j``-th from ``seeds[j]``.

        The same seeds must give the same episodes: evaluation and the first rollout of a run are seeded
        this way. The other envs are left as they are.

        Returns:
            The observation of every env, ``[N, D]`` float32.
        """

    @abstractmethod
    def step(self, actions: torch.Tensor) -> VecStep:
        """Step every env once and reset the envs whose episode ended.

        Args:
            actions: ``[N, A]`` (Box; the env clips them to its bounds) or ``[N]`` (Discrete), on
                :attr:`device`, as the policy sampled them.
        """

    def state_dict(self) -> dict[str, Any] | None:
        """Everything needed to continue the episodes in progress exactly, or None when that cannot be
        saved (the default: on resume the runner then restarts them from fresh resets)."""
        return None

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (taken from an env built with the same arguments)."""
        raise NotImplementedError(f"{type(self).__name__} cannot restore its state")

    def close(self) -> None:
        """Release simulators, processes or device memory (the default holds none)."""
        return None


@runtime_checkable
class CalibratableVecEnv(Protocol):
    """A :class:`VecEnv` whose success criteria can be calibrated from a trained policy's episodes
    (``morse experiment isaac --calibrate``, App. A.2).

    Its success test is a frozen dataclass of float limits, :attr:`criteria`: an episode succeeds when it
    survives to the time limit (ends truncated, not terminated) and each of its statistics is strictly below
    the field of that name. :meth:`ended_criteria` reports those statistics, so that a calibration sets each
    limit from episodes without knowing what the statistics mean. The env's module also offers a task
    factory taking ``criteria=`` (an instance of the same dataclass) to run with the calibrated limits.
    """

    criteria: Any
    """The limits in use: a dataclass whose fields name the statistics (e.g. ``Criteria(distance, ...)``)."""

    def ended_criteria(self) -> dict[str, torch.Tensor]:
        """The statistics of the episodes that ended at the last :meth:`VecEnv.step`, one ``[N]`` float64
        tensor per field of :attr:`criteria`, in the dataclass's field order (read where ``done``; 0
        elsewhere)."""
        ...


class EpisodeSums:
    """Running length and per-term sums of each env's episode, for :class:`VecEnv` implementations.

    Args:
        num_envs: ``N``.
        n_terms: ``K - 1``.
        device: Where the sums live.
    """

    def __init__(self, num_envs: int, n_terms: int, device: torch.device | str) -> None:
        self.length = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.sums = torch.zeros(num_envs, n_terms, dtype=torch.float64, device=device)

    def add(self, terms: torch.Tensor, done: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Fold one step in and restart the envs whose episode ended.

        Args:
            terms: The step's terms, ``[N, K-1]``.
            done: An episode ended at this step, ``[N]`` bool.

        Returns:
            ``(length [N], term_sums [N, K-1])`` of the episodes so far, this step included (the finished
            episodes' totals where ``done``).
        """
        self.length += 1
        self.sums += terms.to(torch.float64)
        out = self.length.clone(), self.sums.clone()
        self.length[done] = 0
        self.sums[done] = 0.0
        return out

    def restart(self, env_ids: Sequence[int] | torch.Tensor | None = None) -> None:
        """Zero the sums of ``env_ids`` (default: all), e.g. at a seeded reset."""
        idx = slice(None) if env_ids is None else torch.as_tensor(env_ids, device=self.length.device)
        self.length[idx] = 0
        self.sums[idx] = 0.0

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"length": self.length.clone(), "sums": self.sums.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.length.copy_(state["length"])
        self.sums.copy_(state["sums"])
