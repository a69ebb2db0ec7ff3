"""``MorseVecEnv``: an rsl-rl ``VecEnv`` whose step also reports the reward components ``R [N, K]``.

rsl-rl's ``VecEnv.step`` returns one summed reward ``[N]``; MORSE needs the components
``R = (R_task, R_h1..R_hn)`` of every step. The wrapper leaves the env's own reward, dones and extras as
they are (rsl-rl's logger still shows the env's return) and adds ``extras["reward_terms"]``, ``[N, K]``:

* columns ``1..n``: the heuristic terms, from a callable ``terms(env, extras) -> [N, n]`` or, by default,
  from the env's Isaac Lab / mjlab ``RewardManager`` (:class:`RewardManagerTerms`);
* column 0: ``R_task``, 1 on the step that ends a successful episode and 0 elsewhere, from a criterion
  ``success(EpisodeStats) -> [N] bool`` on the episode's per-term sums (or the env's ``extras["success"]``).

Why a wrapper rather than a reward hook in the algorithm: the components are the env's business (an
Isaac Lab / mjlab RewardManager already holds them, in ``_step_reward``), the success criterion is the
user's, and an rsl-rl algorithm only sees ``(obs, rewards, dones, extras)``; ``extras`` is the one channel
rsl-rl passes through untouched. :class:`~morse.integrations.rsl_rl.MorsePPO` reads ``reward_term_names``
from the env at construction and ``extras["reward_terms"]`` at every step.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

#: The key of ``extras`` that carries the reward components ``[N, K]`` (column 0 = ``R_task``).
REWARD_TERMS_KEY = "reward_terms"
TASK = "task"


@dataclass
class EpisodeStats:
    """What a success criterion sees at every step (valid during the call only; read, do not keep).

    Attributes:
        names: The heuristic terms' names, in column order.
        term_sums: Per-term sums over each env's episode so far, this step included, ``[N, n]`` (in the
            units of :class:`MorseVecEnv`'s components: for a RewardManager, ``sign(weight) * value * dt``).
        length: Steps of each env's episode so far, this step included, ``[N]``.
        time_out: The episode ended at its time limit on this step (``extras["time_outs"]``), ``[N]`` bool.
        done: The episode ended on this step, ``[N]`` bool; only these entries of the answer are used.
    """

    names: tuple[str, ...]
    term_sums: torch.Tensor
    length: torch.Tensor
    time_out: torch.Tensor
    done: torch.Tensor

    def term(self, name: str) -> torch.Tensor:
        """The episode sums of term ``name``, ``[N]``."""
        if name not in self.names:
            raise KeyError(f"EpisodeStats: no term {name!r}; terms: {list(self.names)}")
        return self.term_sums[:, self.names.index(name)]

    def term_mean(self, name: str) -> torch.Tensor:
        """The per-step mean of term ``name`` over each episode so far, ``[N]``."""
        return self.term(name) / self.length.clamp_min(1)


class RewardManagerTerms:
    """The per-term rewards of an Isaac Lab / mjlab ``RewardManager`` as MORSE components.

    Both managers compute ``value_k = func_k(env) * weight_k * dt`` and keep ``_step_reward[:, k] =
    value_k / dt`` (mjlab: ``/ 1`` when ``scale_by_dt=False``); a term whose weight is 0 is skipped (its
    function is never called). The component is ``sign(weight_k) * func_k(env) * dt`` =
    ``_step_reward[:, k] * dt / |weight_k|``, so that the env's reward is ``sum_k |weight_k| * component_k``:
    the configured magnitudes are the Oracle, inside a ``[0, hi]`` box (the paper's Isaac setting).

    Args:
        env: The VecEnv (its ``unwrapped`` must hold ``reward_manager`` and ``step_dt``).
        names: Terms to use (default: every term with a non-zero weight).

    Raises:
        ValueError: The env has no RewardManager, ``names`` holds an unknown term, or a named term has
            weight 0 (its value is never computed).
    """

    def __init__(self, env: Any, names: Sequence[str] | None = None) -> None:
        base = getattr(env, "unwrapped", env)
        rm = getattr(base, "reward_manager", None)
        if rm is None or not hasattr(rm, "_step_reward"):
            raise ValueError(
                f"MorseVecEnv: {type(env).__name__} has no Isaac Lab / mjlab reward_manager with "
                f"_step_reward; pass terms=callable(env, extras) -> [N, n] and term_names=[...]"
            )
        all_names = list(rm._term_names)
        weights = {n: float(c.weight) for n, c in zip(all_names, rm._term_cfgs, strict=True)}
        names = [n for n in all_names if weights[n] != 0.0] if names is None else list(names)
        unknown = [n for n in names if n not in weights]
        if unknown:
            raise ValueError(f"MorseVecEnv: unknown reward terms {unknown}; the manager has {all_names}")
        zero = [n for n in names if weights[n] == 0.0]
        if zero:
            raise ValueError(
                f"MorseVecEnv: reward terms {zero} have weight 0 in the env config, so the RewardManager "
                f"never computes them; give them a non-zero weight or leave them out of term_names"
            )
        scale = float(base.step_dt) if getattr(rm, "_scale_by_dt", True) else 1.0
        self.names = tuple(names)
        self.weights = {n: abs(weights[n]) for n in names}
        self._rm = rm
        device = rm._step_reward.device
        self._index = torch.tensor([all_names.index(n) for n in names], dtype=torch.long, device=device)
        self._factor = torch.tensor([scale / abs(weights[n]) for n in names], device=device)

    def __call__(self, env: Any, extras: dict) -> torch.Tensor:
        """The components of the step just taken, ``[N, n]``."""
        return self._rm._step_reward[:, self._index] * self._factor


class MorseVecEnv(VecEnv):
    """Adds ``extras["reward_terms"] [N, K]`` (``K = 1 + n``) to an rsl-rl VecEnv's step.

    Args:
        env: The VecEnv (e.g. Isaac Lab's / mjlab's ``RslRlVecEnvWrapper``).
        terms: ``terms(env, extras) -> [N, n]``, the heuristic components of the step just taken; None reads
            the env's RewardManager (:class:`RewardManagerTerms`).
        term_names: The ``n`` names, in column order (required with ``terms``; with a RewardManager, a
            subset of its terms, default all with non-zero weight).
        success: ``success(EpisodeStats) -> [N] bool``, whether each episode that ends on this step
            succeeded; None reads ``extras["success"]`` (``[N]``) from the env.

    Raises:
        ValueError: Names missing, repeated or called ``"task"`` (column 0's name), or see
            :class:`RewardManagerTerms`.
    """

    def __init__(
        self,
        env: VecEnv,
        terms: Callable[[Any, dict], torch.Tensor] | None = None,
        term_names: Sequence[str] | None = None,
        success: Callable[[EpisodeStats], torch.Tensor] | None = None,
    ) -> None:
        self.env = env
        self.num_envs = int(env.num_envs)
        self.num_actions = int(env.num_actions)
        self.device = env.device
        self.manager: RewardManagerTerms | None = None
        if terms is None:
            self.manager = RewardManagerTerms(env, term_names)
            self._terms: Callable[[Any, dict], torch.Tensor] = self.manager
            names = self.manager.names
        elif term_names is None:
            raise ValueError("MorseVecEnv: terms=callable needs term_names=[...] (one name per column)")
        else:
            self._terms, names = terms, tuple(term_names)
        if not names or len(set(names)) != len(names) or TASK in names:
            raise ValueError(f"MorseVecEnv: term_names must be non-empty, unique and not {TASK!r}: {names}")
        self.term_names: tuple[str, ...] = tuple(names)
        self.reward_term_names: tuple[str, ...] = (TASK, *names)
        self._success = success
        self._sums = torch.zeros(self.num_envs, len(names), device=self.device)
        self._length = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)

    # ------------------------------------------------------------------------------ the VecEnv contract
    @property
    def cfg(self) -> Any:  # type: ignore[override]
        return getattr(self.env, "cfg", None)

    @property
    def max_episode_length(self) -> int | torch.Tensor:  # type: ignore[override]
        return self.env.max_episode_length

    @property
    def episode_length_buf(self) -> torch.Tensor:  # type: ignore[override]
        return self.env.episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.env.episode_length_buf = value

    def get_observations(self) -> TensorDict:
        return self.env.get_observations()

    def __getattr__(self, name: str) -> Any:
        # Everything else (unwrapped, step_dt, reset, close, ...) is the wrapped env's.
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """The env's step, with ``extras["reward_terms"]`` ``[N, K]`` added (see the module docstring)."""
        obs, rewards, dones, extras = self.env.step(actions)
        h = self._terms(self.env, extras)
        n = len(self.term_names)
        if not isinstance(h, torch.Tensor) or tuple(h.shape) != (self.num_envs, n):
            got = tuple(h.shape) if isinstance(h, torch.Tensor) else type(h).__name__
            raise ValueError(
                f"MorseVecEnv: terms returned {got}, expected [N, n] = [{self.num_envs}, {n}] for "
                f"{list(self.term_names)}"
            )
        h = h.to(self._sums.dtype)
        self._sums += h
        self._length += 1
        done = dones.reshape(-1).bool()
        task = (self._judge(done, extras) & done).to(h.dtype)
        extras[REWARD_TERMS_KEY] = torch.cat([task.unsqueeze(1), h], 1)
        self._sums[done] = 0.0
        self._length[done] = 0
        return obs, rewards, dones, extras

    def _judge(self, done: torch.Tensor, extras: dict) -> torch.Tensor:
        """Success of the episodes that end on this step, ``[N]`` bool (entries where not done unused)."""
        if self._success is None:
            if "success" not in extras:
                raise ValueError(
                    f"MorseVecEnv: no success criterion: pass success=callable(EpisodeStats) -> [N] bool, "
                    f"or have {type(self.env).__name__}.step put extras['success'] ([N] bool)"
                )
            s = extras["success"]
        else:
            time_out = extras.get("time_outs")
            time_out = torch.zeros_like(done) if time_out is None else time_out.reshape(-1).bool()
            s = self._success(EpisodeStats(self.term_names, self._sums, self._length, time_out, done))
        s = torch.as_tensor(s, device=done.device)
        if s.shape != done.shape:
            raise ValueError(f"MorseVecEnv: success gave shape {tuple(s.shape)}, expected [{self.num_envs}]")
        return s.bool()

    # ------------------------------------------------------------------------------ extras
    def configured_weights(self) -> dict[str, float] | None:
        """The RewardManager's weight magnitudes by component (``task``: 0): the env's own shaped reward
        as MORSE weights; None without a RewardManager."""
        if self.manager is None:
            return None
        return {TASK: 0.0, **self.manager.weights}

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The per-episode sums and lengths (the success criterion's inputs); the simulator's state is not
        included."""
        return {"sums": self._sums.clone(), "length": self._length.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self._sums.copy_(state["sums"])
        self._length.copy_(state["length"])
