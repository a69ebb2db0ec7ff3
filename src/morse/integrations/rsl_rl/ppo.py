"""``MorsePPO``: rsl-rl's PPO on MORSE's shaped reward, with the outer loop between iterations.

The runner is rsl-rl's ``OnPolicyRunner``, unchanged; it resolves ``algorithm.class_name`` and calls
:meth:`MorsePPO.construct_algorithm`. Per step, :meth:`process_env_step` reads the components
``extras["reward_terms"] [N, K]`` (:class:`~morse.integrations.rsl_rl.env.MorseVecEnv`), keeps them in its
own ``[T, N, K]`` buffer and hands rsl-rl's storage the shaped reward ``w(s_t) . R_t``. Per iteration,
:meth:`update` is rsl-rl's PPO update followed by the outer loop
(:class:`morse.trainer.outer_loop.OuterLoop`).

Critics (``algorithm.morse.critic``):

* ``scalar``: rsl-rl's critic, storage and update untouched; at constant weights the update is rsl-rl's
  own PPO on the summed reward (tested to the bit).
* ``k-head``: the critic has K outputs, one per component, each regressing its return normalised by
  running statistics; rsl-rl's storage holds ``[T, N, K]`` values and returns (its update's value loss is
  then the mean over heads), the advantage is the GAE of the shaped reward with the baseline
  ``w(s) . V(s)`` (:func:`morse.inner.base.shaped_gae`), and a time-out bootstraps each heuristic head
  with ``gamma * V_k`` (the task head is not bootstrapped: success is judged once, at the episode's end).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from itertools import chain
from typing import Any
from warnings import warn

import numpy as np
import torch
from rsl_rl.algorithms import PPO
from rsl_rl.storage import RolloutStorage
from rsl_rl.utils import resolve_optimizer
from tensordict import TensorDict
from torch import nn

from morse.inner.base import normalize, shaped_gae
from morse.inner.normalize import RunningNorm
from morse.inner.storage import discounted_returns, gae
from morse.integrations.rsl_rl.build import construct
from morse.integrations.rsl_rl.config import MorseConfig
from morse.integrations.rsl_rl.env import REWARD_TERMS_KEY
from morse.integrations.rsl_rl.objectives import Rollout, RslObjectives
from morse.integrations.rsl_rl.outer import make_outer_loop, outer_stats


def _linears(module: nn.Module) -> list[nn.Linear]:
    return [m for m in module.modules() if isinstance(m, nn.Linear)]


def _rng_devices(device: str | torch.device) -> list[int]:
    d = torch.device(device)
    return [d.index or 0] if d.type == "cuda" else []


class MorsePPO(PPO):
    """rsl-rl's PPO trained on ``w(s) . R`` with MORSE's outer loop (see the module docstring).

    Args:
        actor: rsl-rl's actor model (non-recurrent, stochastic).
        critic: rsl-rl's critic with 1 output (``scalar``) or K (``k-head``).
        storage: rsl-rl's rollout storage.
        reward_term_names: The K component names, ``("task", *terms)`` (the env's ``reward_term_names``).
        morse: ``algorithm.morse`` of the runner config (:class:`MorseConfig` or its dict).
        total_iterations: The run's iterations (the explorer's budget reserve), or None.
        env: The env, whose ``state_dict`` (if any) joins the checkpoint; its ``configured_weights`` serve
            the ``oracle`` method.
        **kwargs: rsl-rl's ``PPO`` arguments (``rnd_cfg``, ``symmetry_cfg`` and multi-GPU are refused).

    Raises:
        ValueError: Fewer than 2 components, a critic whose output size does not match ``critic``'s K,
            or a refused rsl-rl option.
    """

    def __init__(
        self,
        actor: nn.Module,
        critic: nn.Module,
        storage: RolloutStorage,
        reward_term_names: Sequence[str] = (),
        morse: MorseConfig | dict | None = None,
        total_iterations: int | None = None,
        env: Any = None,
        **kwargs: Any,
    ) -> None:
        for key in ("rnd_cfg", "symmetry_cfg", "multi_gpu_cfg"):
            if kwargs.get(key):
                raise ValueError(f"MorsePPO: {key} is not supported (set it to None)")
        super().__init__(actor, critic, storage, **kwargs)
        self.mcfg = MorseConfig.from_dict(morse)
        self.names = tuple(reward_term_names)
        self.k = len(self.names)
        if self.k < 2:
            raise ValueError(
                f"MorsePPO: reward_term_names must name >= 2 components (task + terms), got {self.names}"
            )
        self.k_head = self.mcfg.critic == "k-head"
        out = _linears(self._raw_critic)[-1].out_features
        if out != (self.k if self.k_head else 1):
            raise ValueError(
                f"MorsePPO: critic={self.mcfg.critic!r} needs a critic with {self.k if self.k_head else 1} "
                f"outputs (K = {self.k}: {list(self.names)}), got {out}"
            )
        self.env = env
        self._optimizer_name = kwargs.get("optimizer", "adam")
        self._init_lr = self.learning_rate
        self._dist_init = copy.deepcopy(self._raw_actor.distribution.state_dict())
        self.head_norm = (
            RunningNorm(self.k, clip=float("inf")) if self.k_head and self.mcfg.normalize_returns else None
        )
        self._refresh_head_stats()
        t, n, dev = storage.num_transitions_per_env, storage.num_envs, self.device
        if self.k_head:  # rsl-rl's storage, K-wide where the critic is
            storage.values = torch.zeros(t, n, self.k, device=dev)
            storage.returns = torch.zeros(t, n, self.k, device=dev)
        obs_dim = int(self._raw_actor.obs_dim)
        self.components = torch.zeros(t, n, self.k, device=dev)  # [T, N, K]
        self.weight_obs = torch.zeros(t + 1, n, obs_dim, device=dev)  # [T + 1, N, D]
        self.fixed_rewards = torch.zeros(t, n, device=dev)  # [T, N], scalar critic's time-out bootstrap
        self.ep_sums = torch.zeros(n, self.k, device=dev)  # [N, K]
        self.ep_start = torch.zeros(n, dtype=torch.long, device=dev)  # [N]
        self.global_step = 0
        self._t = 0
        self._last: dict[str, torch.Tensor] = {}
        configured = getattr(env, "configured_weights", lambda: None)()
        self.outer = make_outer_loop(self.mcfg, self.names, obs_dim, dev, configured)
        self.total_iterations = self.mcfg.total_iterations or total_iterations
        self.objectives = RslObjectives(
            self._raw_actor,
            self.mcfg.critic,
            self.gamma,
            self.lam,
            not self.normalize_advantage_per_mini_batch,
        )
        self.last_stats: dict[str, Any] = {}

    # ------------------------------------------------------------------------------ rollout
    def _weight_input(self, obs: TensorDict) -> torch.Tensor:
        """``w(s)``'s input: the actor's observation groups, normalised as the actor sees them, ``[N, D]``."""
        a = self._raw_actor
        return a.obs_normalizer(torch.cat([obs[g] for g in a.obs_groups], dim=-1))

    def _components(self, extras: dict) -> torch.Tensor:
        r = extras.get(REWARD_TERMS_KEY)
        n = self.storage.num_envs
        if r is None:
            raise ValueError(
                f"MorsePPO: the env's extras have no {REWARD_TERMS_KEY!r} ([N, K] reward components); "
                f"wrap the env in morse.integrations.rsl_rl.MorseVecEnv"
            )
        if tuple(r.shape) != (n, self.k):
            raise ValueError(
                f"MorsePPO: extras[{REWARD_TERMS_KEY!r}] has shape {tuple(r.shape)}, expected [N, K] = "
                f"[{n}, {self.k}] for {list(self.names)}"
            )
        return r.to(self.device, torch.float32)

    def _refresh_head_stats(self) -> None:
        """Cache the per-head ``(mean, std)`` of the returns in reward units, ``[K]`` each, on the device
        (after every change of the statistics: one transfer per iteration, not per step)."""
        hn, k, dev = self.head_norm, self.k, self.device
        if hn is None:
            self._head_stats = (torch.zeros(k, device=dev), torch.ones(k, device=dev))
            return
        var = torch.as_tensor(hn.var, dtype=torch.float64)
        mean = torch.as_tensor(hn.mean, dtype=torch.float64)
        self._head_stats = (mean.to(dev, torch.float32), torch.sqrt(var + hn.eps).to(dev, torch.float32))

    def _denorm(self, v: torch.Tensor) -> torch.Tensor:
        """K-head values from the critic's (normalised) units to reward units, ``[..., K]``."""
        mean, std = self._head_stats
        return v * std + mean

    def process_env_step(
        self, obs: TensorDict, rewards: torch.Tensor, dones: torch.Tensor, extras: dict[str, Any]
    ) -> None:
        """Store ``R [N, K]`` and hand rsl-rl the shaped reward ``w(s_t) . R_t``."""
        comps = self._components(extras)
        t = self._t
        w_in = self._weight_input(self.transition.observations)
        self.weight_obs[t].copy_(w_in)
        w = self.outer.weights(w_in)  # [N, K]
        time_outs = extras.get("time_outs")
        time_outs = None if time_outs is None else time_outs.to(self.device).reshape(-1).float()
        self._track_episodes(comps, dones)
        if self.k_head:
            if time_outs is not None:  # rsl-rl's bootstrap (with V(s_t)), per heuristic head
                v = self._denorm(self.transition.values)
                comps = comps.clone()
                comps[:, 1:] += self.gamma * v[:, 1:] * time_outs.unsqueeze(1)
            self.components[t].copy_(comps)
            self.actor.update_normalization(obs)
            self.critic.update_normalization(obs)
            self.transition.rewards = (w * comps).sum(-1)
            self.transition.dones = dones
            self.storage.add_transition(self.transition)
            self.transition.clear()
            self.actor.reset(dones)
            self.critic.reset(dones)
        else:
            self.components[t].copy_(comps)
            boot = 0.0 if time_outs is None else self.gamma * self.transition.values[:, 0] * time_outs
            self.fixed_rewards[t] = boot
            super().process_env_step(obs, (w * comps).sum(-1), dones, extras)
        self._t += 1

    def _track_episodes(self, comps: torch.Tensor, dones: torch.Tensor) -> None:
        """Episode sums of the components; an ended episode's success (``R_task > 0``) goes to ``P``."""
        self.ep_sums += comps
        idx = dones.reshape(-1).nonzero().reshape(-1)
        if idx.numel():
            success = (comps[idx, 0] > 0).tolist()
            self.outer.record_episodes(success, self.ep_start[idx].tolist())
            self.outer.add_window(self.ep_sums[idx].tolist())
            self.ep_sums[idx] = 0.0
            self.ep_start[idx] = self.global_step + 1
        self.global_step += 1

    def compute_returns(self, obs: TensorDict) -> None:
        """Values, advantages and returns: rsl-rl's (scalar) or per head (K-head); keeps what ``G`` needs."""
        st = self.storage
        self.weight_obs[st.num_transitions_per_env].copy_(self._weight_input(obs))
        last = self.critic(obs).detach()
        dones = st.dones[..., 0].float()
        if not self.k_head:
            super().compute_returns(obs)
            task_ret = discounted_returns(
                self.components[..., :1], dones, torch.zeros_like(last), self.gamma
            )[..., 0]
            self._last = {
                "values": st.values,
                "last_values": last,
                "task_advantages": task_ret - task_ret.mean(),
            }
            return
        values, last_values = self._denorm(st.values), self._denorm(last)
        adv, ret = gae(self.components, values, dones, last_values, self.gamma, self.lam)
        self._last = {"values": values, "last_values": last_values, "task_advantages": adv[..., 0]}
        w = self.outer.weights(self.weight_obs)  # [T + 1, N, K]
        shaped = shaped_gae(self._rollout(), w, self.gamma, self.lam)
        if self.head_norm is not None:
            self.head_norm.update(ret.reshape(-1, self.k).double().cpu().numpy())
            self._refresh_head_stats()
        mean, std = self._head_stats  # the updated statistics, as morse's PPO uses them
        st.returns, st.values = (ret - mean) / std, (values - mean) / std
        st.advantages = (shaped if self.normalize_advantage_per_mini_batch else normalize(shaped)).unsqueeze(
            -1
        )

    def _rollout(self) -> Rollout:
        st, last = self.storage, self._last
        return Rollout(
            obs=st.observations,
            actions=st.actions,
            logp=st.actions_log_prob[..., 0],
            rewards=self.components,
            dones=st.dones[..., 0].float(),
            values=last["values"],
            last_values=last["last_values"],
            weight_obs=self.weight_obs,
            task_advantages=last["task_advantages"],
            fixed_rewards=None if self.k_head else self.fixed_rewards,
        )

    # ------------------------------------------------------------------------------ update
    def update(self) -> dict[str, float]:
        """rsl-rl's PPO update, then the outer loop; the loss dict gains ``morse/...`` entries."""
        self.outer.before_update(self)
        # Tensors made under the runner's inference mode cannot be saved for backward: clone them here.
        batch = self._rollout()
        for f in ("values", "last_values", "task_advantages", "rewards", "weight_obs", "logp", "dones"):
            setattr(batch, f, getattr(batch, f).clone())
        if batch.fixed_rewards is not None:
            batch.fixed_rewards = batch.fixed_rewards.clone()
        losses = super().update()
        left = 10**9 if self.total_iterations is None else self.total_iterations - self.outer.iteration - 1
        step = self.outer.after_update(self, self.objectives, batch, left)
        stats = outer_stats(self.outer, step, self.names)
        self._t = 0
        self.last_stats = stats
        nan = float("nan")
        out = {f"morse/w_{n}": v for n, v in stats["weights"].items()}
        out["morse/perf"] = nan if stats["perf"] is None else stats["perf"]
        out["morse/hypergrad_norm"] = nan if stats["hypergrad_norm"] is None else stats["hypergrad_norm"]
        out["morse/jumps"] = float(stats["jumps"])
        return {**losses, **out}

    def finish(self) -> bool:
        """After ``runner.learn``: go back to the best point (weights and policy) if it beats the current
        one (``morse``); returns whether it did."""
        return self.outer.finish(self)

    # ------------------------------------------------------------------------------ the outer loop's host
    def snapshot(self) -> dict[str, Any]:
        policy = {
            "actor": self._raw_actor.state_dict(),
            "critic": self._raw_critic.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "learning_rate": self.learning_rate,
            "head_norm": None if self.head_norm is None else self.head_norm.state_dict(),
        }
        return {"policy": copy.deepcopy(policy)}

    def restore(self, snap: dict[str, Any]) -> None:
        snap = copy.deepcopy(snap["policy"])
        self._raw_actor.load_state_dict(snap["actor"])
        self._raw_critic.load_state_dict(snap["critic"])
        self.optimizer.load_state_dict(snap["optimizer"])
        self.learning_rate = snap["learning_rate"]
        if self.head_norm is not None:
            self.head_norm.load_state_dict(snap["head_norm"])
            self._refresh_head_stats()

    def reset_policy(self, index: int) -> None:
        """A jump's reset, the ``index``-th of the run: the actor's MLP re-drawn (seeded by the run's seed
        and ``index``, the global RNG left as it was), its
        distribution parameters (e.g. std) back to their initial values, the critic's last layer re-drawn,
        a fresh optimiser at the initial learning rate. Observation and return statistics are kept."""
        actor = self._raw_actor
        seed = int(np.random.SeedSequence([self.mcfg.seed, index]).generate_state(1)[0])
        with torch.random.fork_rng(devices=_rng_devices(self.device)):
            torch.manual_seed(seed)
            for m in _linears(actor.mlp):
                m.reset_parameters()
            actor.distribution.init_mlp_weights(actor.mlp)
            _linears(self._raw_critic)[-1].reset_parameters()
        actor.distribution.load_state_dict(self._dist_init)
        self.learning_rate = self._init_lr
        params = chain(self._raw_actor.parameters(), self._raw_critic.parameters())
        self.optimizer = resolve_optimizer(self._optimizer_name)(params, lr=self._init_lr)  # type: ignore[operator]

    # ------------------------------------------------------------------------------ checkpoint
    def save(self) -> dict:
        """rsl-rl's checkpoint dict plus ``morse_state_dict``: the outer loop, the return statistics, the
        episode book-keeping, the env wrapper's state and the RNG states (so a resume is exact)."""
        saved = super().save()
        cuda = torch.device(self.device).type == "cuda"
        saved["morse_state_dict"] = {
            "config": self.mcfg.to_dict(),
            "names": list(self.names),
            "outer": self.outer.state_dict(),
            "head_norm": None if self.head_norm is None else self.head_norm.state_dict(),
            "ep_sums": self.ep_sums.clone(),
            "ep_start": self.ep_start.clone(),
            "global_step": self.global_step,
            "learning_rate": self.learning_rate,
            "env": self.env.state_dict() if hasattr(self.env, "state_dict") else None,
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state_all() if cuda else None,
        }
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None = None, strict: bool = True) -> bool:
        """rsl-rl's load, then MORSE's state (``load_cfg["morse"]``, default on); restores the global RNG
        states saved with the checkpoint.

        Raises:
            ValueError: The checkpoint's components differ from this run's.
        """
        out = super().load(loaded_dict, load_cfg, strict)
        s = loaded_dict.get("morse_state_dict")
        if s is None:
            warn(
                "MorsePPO.load: the checkpoint has no MORSE state; the outer loop starts afresh", stacklevel=2
            )
            return out
        if load_cfg is not None and not load_cfg.get("morse", True):
            return out
        if tuple(s["names"]) != self.names:
            raise ValueError(
                f"MorsePPO.load: checkpoint components {s['names']} != this run's {list(self.names)}"
            )
        self.outer.load_state_dict(s["outer"])
        if self.head_norm is not None:
            self.head_norm.load_state_dict(s["head_norm"])
            self._refresh_head_stats()
        self.ep_sums.copy_(s["ep_sums"])
        self.ep_start.copy_(s["ep_start"])
        self.global_step = s["global_step"]
        self.learning_rate = s["learning_rate"]
        if s["env"] is not None and hasattr(self.env, "load_state_dict"):
            self.env.load_state_dict(s["env"])
        torch.set_rng_state(s["torch_rng"])
        if s["cuda_rng"] is not None:
            torch.cuda.set_rng_state_all(s["cuda_rng"])
        return out

    # ------------------------------------------------------------------------------ construction
    @staticmethod
    def construct_algorithm(obs: TensorDict, env: Any, cfg: dict, device: str) -> MorsePPO:
        """Called by rsl-rl's ``OnPolicyRunner``: :func:`morse.integrations.rsl_rl.build.construct`."""
        return construct(obs, env, cfg, device)
