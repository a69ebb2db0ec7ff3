"""mjlab tasks as morse Tasks: ``morse train mjlab:<task id>`` or :func:`task` (extra ``mjlab``).

mjlab pins ``mujoco~=3.11``, so it lives in a venv of its own (``make setup-mjlab`` builds ``.venv-mjlab``);
it is not part of ``morse-rl[all]``.

What the Task is made of, read from the task's registered env and rsl-rl runner configs:

* **Terms**: every term of the env's ``RewardManager``, in its order, as the component
  ``sign(w_k) * func_k(env) * dt`` (``dt`` = ``step_dt``; 1 with ``scale_rewards_by_dt=False``), the
  convention of :class:`morse.integrations.rsl_rl.RewardManagerTerms`: the env's own reward of a step is
  ``sum_k |w_k| * component_k``. mjlab keeps ``_step_reward[:, k] = func_k * w_k`` and never calls the
  function of a weight-0 term; those are evaluated here right after the manager's own ``compute`` (same
  step, same state: :class:`_ZeroWeightTerms`), so mjlab's reward is untouched to the bit. A weight-0
  term has no configured sign: ``-1`` where its function's name says it is a cost (``penalty``, ``cost``,
  ``_l1``, ``_l2``, ``limits``), else ``+1``; ``zero_weight_signs`` overrides.
* **Oracle**: the configured magnitudes ``|w_k|`` (``task``: 0), times one factor ``c = hi / max |w|``
  where the largest exceeds the bounds' ``hi`` (ratios kept): the shaped reward under the Oracle is
  ``c`` times mjlab's own (:func:`oracle_weights`).
* **Success**: the user's ``success(EpisodeStats) -> [N] bool`` (as for
  :class:`~morse.integrations.rsl_rl.MorseVecEnv`), judged on each episode as it ends; for the velocity
  tasks the default is the paper's Unitree-A1 criteria (:class:`VelocityCriteria`).
* **Observations**: the groups of the runner's ``obs_groups["actor"]``, concatenated, ``[N, D]``.

Resets and randomness: the env runs with ``auto_reset=False`` (a step returns the terminal observation,
``final_obs``; :class:`MjlabVecEnv` then resets the ended envs), and every call into mjlab runs on a torch
generator state of the VecEnv's own, swapped in and out around the call: mjlab draws its randomness
(startup randomisation, resets, commands, pushes, observation noise) from torch's global generator, which
the learner's sampling also uses. ``reset(seeds)`` seeds that state from all the seeds together, so the
same seeds (for the same envs, under the same actions) give the same episodes; one env's episode is not
independent of the others' (mjlab draws batched). ``state_dict`` is None: the simulator and the managers'
buffers (commands, action and observation histories, contact timers) cannot be saved, so a resumed run
restarts its episodes from fresh resets.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from morse.tasks.task import Task, TaskError
from morse.tasks.vec_env import EpisodeSums, VecEnv, VecStep

try:
    import mjlab.tasks  # noqa: F401  (registers the shipped tasks)
    from mjlab.envs import ManagerBasedRlEnv
    from mjlab.tasks.registry import list_tasks, load_env_cfg, load_rl_cfg

    from morse.integrations.rsl_rl.env import EpisodeStats
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise ImportError(
        "morse.integrations.mjlab needs mjlab (pip install 'morse-rl[mjlab]'); mjlab pins mujoco~=3.11, so "
        "install it in a venv of its own: make setup-mjlab"
    ) from exc

__all__ = ["EpisodeStats", "MjlabVecEnv", "RewardTerms", "VelocityCriteria", "oracle_weights", "task"]

SuccessFn = Callable[[EpisodeStats], torch.Tensor]

#: Weight boxes of the two levels: the paper's Easy (its Isaac tasks' box) and Hard.
LEVELS = {"easy": (0.0, 1.0), "hard": (-1.0, 1.0)}
#: A weight-0 term whose function's name matches this is a cost: its component gets sign -1.
_COST_NAME = re.compile(r"penalty|cost|_l1$|_l2$|limits")


@dataclass(frozen=True)
class RewardTerms:
    """A RewardManager's terms as morse components ``sign_k * func_k * scale``.

    Attributes:
        names: Term names, in the manager's order.
        weights: Configured weights (0 for the terms mjlab skips).
        signs: ``sign(w_k)``, or for a weight-0 term the sign chosen for it (see the module docstring).
        scale: ``step_dt`` where the env scales rewards by dt, else 1.
        params: Each term's ``params`` (e.g. a tracking kernel's ``std``).
    """

    names: tuple[str, ...]
    weights: tuple[float, ...]
    signs: tuple[float, ...]
    scale: float
    params: tuple[dict[str, Any], ...]

    @classmethod
    def from_cfg(cls, env_cfg: Any, zero_weight_signs: Mapping[str, float] | None = None) -> RewardTerms:
        """The terms of an mjlab ``ManagerBasedRlEnvCfg`` (``None`` entries dropped, as mjlab does).

        Raises:
            TaskError: ``zero_weight_signs`` names a term that is not weight-0, or a sign other than +-1.
        """
        rewards = [(n, c) for n, c in env_cfg.rewards.items() if c is not None]
        names = tuple(n for n, _ in rewards)
        weights = tuple(float(c.weight) for _, c in rewards)
        given = dict(zero_weight_signs or {})
        bad = sorted(n for n in given if n not in names or weights[names.index(n)] != 0.0)
        if bad:
            zero = [n for n, w in zip(names, weights, strict=True) if w == 0.0]
            raise TaskError(f"zero_weight_signs: {bad} are not weight-0 terms; the weight-0 terms: {zero}")
        if any(s not in (1, -1) for s in given.values()):
            raise TaskError(f"zero_weight_signs must be +1 or -1, got {given}")
        signs = tuple(
            math.copysign(1.0, w) if w != 0.0 else float(given.get(n, _default_sign(c.func)))
            for (n, c), w in zip(rewards, weights, strict=True)
        )
        step_dt = float(env_cfg.sim.mujoco.timestep * env_cfg.decimation)
        scale = step_dt if env_cfg.scale_rewards_by_dt else 1.0
        return cls(names, weights, signs, scale, tuple(dict(c.params) for _, c in rewards))

    def raw_mean(self, stats: EpisodeStats, name: str) -> torch.Tensor:
        """Per-step mean of term ``name``'s function value over each episode, ``[N]``."""
        k = self.names.index(name)
        return stats.term_mean(name) / (self.signs[k] * self.scale)


def _default_sign(func: Any) -> float:
    name = getattr(func, "__name__", type(func).__name__)
    return -1.0 if _COST_NAME.search(name) else 1.0


def oracle_weights(terms: RewardTerms, bounds: tuple[float, float]) -> tuple[dict[str, float], float]:
    """The configured weight magnitudes as morse weights, scaled by one factor to fit ``bounds``.

    Returns:
        ``({"task": 0, name: c * |w|}, c)`` with ``c = min(1, hi / max |w|)``: under these weights the
        shaped reward is ``c`` times mjlab's own.

    Raises:
        TaskError: The bounds exclude 0 (the weight-0 terms' and ``task``'s Oracle weight).
    """
    lo, hi = bounds
    if not lo <= 0.0 < hi:
        raise TaskError(f"mjlab: the Oracle needs 0 inside the bounds (weight-0 terms, 'task'), got {bounds}")
    top = max(abs(w) for w in terms.weights)
    c = 1.0 if top <= hi else hi / top
    return {"task": 0.0, **{n: abs(w) * c for n, w in zip(terms.names, terms.weights, strict=True)}}, c


@dataclass(frozen=True)
class VelocityCriteria:
    """The paper's Unitree-A1 success (``tab:definition``: L2 tracking error < 0.22, L2 action rate < 40),
    judged on episode means of the velocity task's terms.

    An episode succeeds when it reaches the time limit (the robot did not fall) and

    * its linear tracking kernel ``exp(-e^2 / std^2)`` (mjlab's ``track_linear_velocity``, ``e`` the base
      velocity error) has a per-step mean of at least ``exp(-tracking_error^2 / std^2)``: the error
      implied by the mean kernel, ``std * sqrt(-ln mean)``, is below ``tracking_error`` (by Jensen, a bound
      no stricter than the RMS error's);
    * its action rate ``||a_t - a_{t-1}||^2`` (``action_rate_l2``) has a per-step mean below ``action_rate``.

    Attributes:
        tracking_error: Velocity tracking error bound, m/s.
        action_rate: Bound on the per-step mean of the squared action change (raw policy actions).
        tracking_term: The tracking kernel's term name.
        action_rate_term: The action-rate term's name.
    """

    tracking_error: float = 0.22
    action_rate: float = 40.0
    tracking_term: str = "track_linear_velocity"
    action_rate_term: str = "action_rate_l2"

    def success_fn(self, terms: RewardTerms) -> SuccessFn:
        """The criterion over ``terms``' components.

        Raises:
            TaskError: A term is missing, or the tracking term has no ``std`` param.
        """
        missing = [n for n in (self.tracking_term, self.action_rate_term) if n not in terms.names]
        if missing:
            raise TaskError(f"VelocityCriteria: no reward terms {missing}; the env has {list(terms.names)}")
        std = terms.params[terms.names.index(self.tracking_term)].get("std")
        if std is None:
            raise TaskError(f"VelocityCriteria: term {self.tracking_term!r} has no 'std' param")
        kernel_min = math.exp(-((self.tracking_error / float(std)) ** 2))

        def success(stats: EpisodeStats) -> torch.Tensor:
            tracking = terms.raw_mean(stats, self.tracking_term) >= kernel_min
            smooth = terms.raw_mean(stats, self.action_rate_term) < self.action_rate
            return stats.time_out & tracking & smooth

        return success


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


def task(
    task_id: str,
    success: SuccessFn | None = None,
    num_envs: int = 50,
    device: str = "cpu",
    level: str = "easy",
    zero_weight_signs: Mapping[str, float] | None = None,
    env_cfg: Any = None,
    verbose: bool = False,
) -> Task:
    """An mjlab task as a morse Task (see the module docstring for its terms, Oracle and success).

    Training defaults: PPO with the task's rsl-rl runner settings (rollout length, epochs, minibatches,
    learning rate adapted to its KL, value and entropy coefficients, network widths) and the outer-loop
    cadence of the paper's Unitree-A1 (``tab:hyperparameter``: a weight step every 20 epochs, an
    exploration check every 250).

    Args:
        task_id: An mjlab task id, e.g. ``"Mjlab-Velocity-Flat-Unitree-Go1"``.
        success: ``success(EpisodeStats) -> [N] bool``; default for ``*-Velocity-*`` tasks:
            :class:`VelocityCriteria` (the paper's A1 criteria), required for the others.
        num_envs: The default ``n_envs`` of a run (the paper's Isaac runs: 50).
        device: The default ``device`` of a run (the env's and the learner's).
        level: ``"easy"`` (weights in ``[0, 1]``, the paper's Isaac setting) or ``"hard"`` (``[-1, 1]``).
        zero_weight_signs: Signs of weight-0 terms (default: from their function's name).
        env_cfg: The env config to use instead of the registered one (e.g. a shorter episode).
        verbose: Let mjlab print its managers' tables when it builds an env.

    Raises:
        TaskError: Unknown task id or level, no success criterion for a non-velocity task.
    """
    if task_id not in list_tasks():
        raise TaskError(f"unknown mjlab task {task_id!r}; mjlab has: {', '.join(list_tasks())}")
    if level not in LEVELS:
        raise TaskError(f"mjlab: unknown level {level!r}; valid levels: {', '.join(LEVELS)}")
    cfg = copy.deepcopy(env_cfg) if env_cfg is not None else load_env_cfg(task_id)
    rl = load_rl_cfg(task_id)
    terms = RewardTerms.from_cfg(cfg, zero_weight_signs)
    bounds = LEVELS[level]
    oracle, _ = oracle_weights(terms, bounds)
    if success is None:
        if "-Velocity-" not in task_id:
            raise TaskError(f"mjlab task {task_id!r}: give success=fn(EpisodeStats) -> [N] bool")
        success = VelocityCriteria().success_fn(terms)
        judged = "the paper's A1 criteria (tracking error < 0.22, action rate < 40)"
    else:
        judged = "the user's criterion"
    groups = tuple(rl.obs_groups.get("actor") or rl.obs_groups.get("policy") or ("actor",))
    clip = rl.clip_actions

    def make_vec_env(n: int, seed: int, dev: str) -> MjlabVecEnv:
        return MjlabVecEnv(cfg, groups, clip, n, seed, dev, success, zero_weight_signs, verbose)

    alg = rl.algorithm
    steps = int(rl.num_steps_per_env)
    episode_steps = math.ceil(cfg.episode_length_s / (cfg.sim.mujoco.timestep * cfg.decimation))
    return Task(
        name=task_id,
        make_vec_env=make_vec_env,
        terms=terms.names,
        bounds=bounds,
        oracle=oracle,
        description=f"mjlab {task_id}: its {len(terms.names)} RewardManager terms; success: {judged}",
        defaults={
            "algo": "ppo",
            "n_envs": num_envs,
            "n_steps": steps,
            "device": device,
            "grad_every": 20,
            "explore_every": 250,
            "episode_steps": episode_steps,
            "ppo_config": {
                "n_epochs": int(alg.num_learning_epochs),
                "lr": float(alg.learning_rate),
                "batch_size": max(1, num_envs * steps // int(alg.num_mini_batches)),
                "desired_kl": float(alg.desired_kl) if alg.schedule == "adaptive" else None,
                "vf_coef": float(alg.value_loss_coef),
                "ent_coef": float(alg.entropy_coef),
                "gamma": float(alg.gamma),
                "gae_lambda": float(alg.lam),
                "clip_range": float(alg.clip_param),
                "max_grad_norm": float(alg.max_grad_norm),
                "hidden": tuple(rl.actor.hidden_dims),
            },
        },
    )
