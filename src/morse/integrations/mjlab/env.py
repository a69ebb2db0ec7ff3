"""``N`` envs of an mjlab task as a morse VecEnv (:mod:`morse.integrations.mjlab`'s docstring)."""

from __future__ import annotations

import contextlib
import copy
import io
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from mjlab.envs import ManagerBasedRlEnv

from morse.integrations.mjlab.terms import RewardTerms, SuccessFn
from morse.integrations.rsl_rl.env import EpisodeStats
from morse.tasks.task import TaskError
from morse.tasks.vec_env import EpisodeSums, VecEnv, VecStep


class _ZeroWeightTerms:
    """Evaluates a RewardManager's weight-0 terms, which its ``compute`` skips, right after it.

    It replaces the manager's ``compute`` on the instance (the env calls ``reward_manager.compute(dt)``
    once per step, after the terminations and before any reset), so the terms see the same state as the
    others, and returns the manager's reward unchanged. A placeholder weight instead would have added
    ``eps * func * dt`` to mjlab's reward and divided the value back out of ``eps``.
    """

    def __init__(self, env: Any, index: Sequence[int]) -> None:
        self._env, self._rm, self._index = env, env.reward_manager, list(index)
        self._compute = self._rm.compute
        self.values = torch.zeros(env.num_envs, len(self._index), device=env.device)
        self._rm.compute = self.compute

    def compute(self, dt: float) -> torch.Tensor:
        reward = self._compute(dt)
        for j, k in enumerate(self._index):
            cfg = self._rm._term_cfgs[k]
            value = cfg.func(self._env, **cfg.params)
            self.values[:, j] = torch.nan_to_num(value, nan=0.0, posinf=0.0, neginf=0.0)  # as mjlab does
        return reward


class MjlabVecEnv(VecEnv):
    """``N`` envs of an mjlab task as a morse :class:`~morse.tasks.vec_env.VecEnv` (module docstring).

    Args:
        env_cfg: The task's ``ManagerBasedRlEnvCfg`` (copied; ``num_envs``, ``seed``, ``auto_reset`` set).
        obs_groups: Observation groups concatenated into the policy's observation.
        clip_actions: Clip actions to ``[-c, c]`` (the runner config's ``clip_actions``), None: unbounded.
        num_envs: ``N``.
        seed: Seeds the env's construction (startup randomisation) and first reset.
        device: ``"cpu"`` or ``"cuda:i"``.
        success: ``success(EpisodeStats) -> [N] bool`` (entries of envs not ending unused).
        zero_weight_signs: Signs of weight-0 terms (:meth:`RewardTerms.from_cfg`).
        verbose: Let mjlab print its managers' tables while it builds the env.

    Attributes:
        reward: mjlab's own reward of the last step, ``[N]`` (its ``reward_buf``; for checks and logs).
    """

    def __init__(
        self,
        env_cfg: Any,
        obs_groups: Sequence[str],
        clip_actions: float | None,
        num_envs: int,
        seed: int,
        device: str | torch.device,
        success: SuccessFn,
        zero_weight_signs: Mapping[str, float] | None = None,
        verbose: bool = False,
    ) -> None:
        cfg = copy.deepcopy(env_cfg)
        cfg.scene.num_envs = int(num_envs)
        cfg.seed = None  # mjlab's own seeding reseeds every global RNG (and PYTHONHASHSEED); ours is private
        cfg.auto_reset = False  # step returns the terminal observation; we reset (final_obs)
        self.terms = RewardTerms.from_cfg(cfg, zero_weight_signs)
        self.device = torch.device(device)
        self._cuda = [self.device.index or 0] if self.device.type == "cuda" else []
        self._rng: dict[str, torch.Tensor] = {}
        quiet = contextlib.nullcontext() if verbose else contextlib.redirect_stdout(io.StringIO())
        with self._own_rng(seed), quiet:
            self.env = ManagerBasedRlEnv(cfg, device=str(self.device))
        rm = self.env.reward_manager
        if tuple(rm._term_names) != self.terms.names:
            raise TaskError(f"mjlab: RewardManager terms {rm._term_names} != the config's {self.terms.names}")
        self.num_envs = int(num_envs)
        self.term_names = self.terms.names
        self.max_episode_steps = int(self.env.max_episode_length)
        self._finite_horizon = bool(cfg.is_finite_horizon)
        self._obs_groups = tuple(obs_groups)
        self._clip = clip_actions
        self._success = success
        w = torch.tensor(self.terms.weights, device=self.device)
        s = torch.tensor(self.terms.signs, device=self.device)
        zero = (w == 0).nonzero().reshape(-1)
        self._zero = _ZeroWeightTerms(self.env, zero.tolist())
        self._zero_index = zero
        self._zero_factor = s[zero] * self.terms.scale
        self._factor = torch.where(w == 0, torch.zeros_like(w), self.terms.scale / w.abs())
        dim = self.env.action_manager.total_action_dim
        bound = np.inf if clip_actions is None else float(clip_actions)
        self.action_space = gym.spaces.Box(-bound, bound, shape=(dim,), dtype=np.float32)
        self.episode = EpisodeSums(self.num_envs, len(self.term_names), self.device)
        self.reward = torch.zeros(self.num_envs, device=self.device)
        with self._own_rng():
            obs, _ = self.env.reset()
        self.obs_dim = int(self._policy_obs(obs).shape[1])

    # ------------------------------------------------------------------------------------------- rng
    @contextlib.contextmanager
    def _own_rng(self, seed: int | None = None) -> Iterator[None]:
        """Run mjlab on this VecEnv's torch generator state (seeded anew with ``seed``), leaving the caller's
        global generators as they were."""
        with torch.random.fork_rng(devices=self._cuda):
            if seed is not None:
                torch.default_generator.manual_seed(int(seed))
                for d in self._cuda:
                    with torch.cuda.device(d):
                        torch.cuda.manual_seed(int(seed))
            else:
                torch.set_rng_state(self._rng["cpu"])
                if self._cuda:
                    torch.cuda.set_rng_state(self._rng["cuda"], self._cuda[0])
            try:
                yield
            finally:
                self._rng["cpu"] = torch.get_rng_state()
                if self._cuda:
                    self._rng["cuda"] = torch.cuda.get_rng_state(self._cuda[0])

    # ------------------------------------------------------------------------------------------- contract
    def _policy_obs(self, obs: Mapping[str, Any]) -> torch.Tensor:
        parts = []
        for g in self._obs_groups:
            x = obs.get(g)
            if not isinstance(x, torch.Tensor) or x.dim() != 2:
                raise TaskError(
                    f"mjlab: observation group {g!r} is not a concatenated [N, D] tensor "
                    f"(got {type(x).__name__}); morse needs flat observations"
                )
            parts.append(x.to(torch.float32))
        return torch.cat(parts, 1)

    def reset(self, seeds: Sequence[int], env_ids: Sequence[int] | None = None) -> torch.Tensor:
        """Fresh episodes in ``env_ids`` (default all), drawn from all of ``seeds`` together."""
        ids = list(range(self.num_envs)) if env_ids is None else [int(i) for i in env_ids]
        if len(seeds) != len(ids):
            raise ValueError(f"mjlab: {len(seeds)} seeds for {len(ids)} envs")
        seed = int(np.random.SeedSequence([int(s) for s in seeds]).generate_state(1)[0])
        index = torch.tensor(ids, dtype=torch.long, device=self.device)
        with self._own_rng(seed):
            obs, _ = self.env.reset(env_ids=index)
        self.episode.restart(index)
        return self._policy_obs(obs).clone()

    def components(self) -> torch.Tensor:
        """The terms of the step just taken, ``[N, K-1]``: ``sign_k * func_k * scale``."""
        terms = self.env.reward_manager._step_reward * self._factor
        terms[:, self._zero_index] = self._zero.values * self._zero_factor
        return terms

    @torch.no_grad()
    def step(self, actions: torch.Tensor) -> VecStep:
        a = actions.to(self.device, torch.float32)
        if self._clip is not None:
            a = a.clamp(-self._clip, self._clip)
        with self._own_rng():
            obs, reward, terminated, time_out, _ = self.env.step(a)
        self.reward = reward.clone()
        terms = self.components()
        final_obs = self._policy_obs(obs).clone()
        terminated, time_out = terminated.clone(), time_out.clone()
        if self._finite_horizon:  # the time limit ends the task: no bootstrap beyond it
            terminated, truncated = terminated | time_out, torch.zeros_like(time_out)
        else:
            truncated = time_out & ~terminated
        done = terminated | truncated
        length, sums = self.episode.add(terms, done)
        success = done & self._judge(sums, length, time_out & ~terminated, done)
        obs_next = final_obs
        if bool(done.any()):
            with self._own_rng():
                fresh, _ = self.env.reset(env_ids=done.nonzero().reshape(-1))
            obs_next = torch.where(done.unsqueeze(1), self._policy_obs(fresh), final_obs)
        return VecStep(obs_next, final_obs, terms, terminated, truncated, success, length, sums)

    def _judge(
        self, sums: torch.Tensor, length: torch.Tensor, time_out: torch.Tensor, done: torch.Tensor
    ) -> torch.Tensor:
        s = self._success(EpisodeStats(self.term_names, sums, length, time_out, done))
        s = torch.as_tensor(s, device=self.device)
        if tuple(s.shape) != (self.num_envs,):
            raise TaskError(f"mjlab: success gave shape {tuple(s.shape)}, expected [{self.num_envs}]")
        return s.bool()

    def state_dict(self) -> None:
        """None: the simulator's and the managers' state cannot be saved (a resume restarts episodes)."""
        return None

    def close(self) -> None:
        self.env.close()
