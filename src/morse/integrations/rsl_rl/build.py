"""Building ``MorsePPO`` from an rsl-rl runner config (what ``PPO.construct_algorithm`` does, K-wide)."""

from __future__ import annotations

import copy
from typing import Any

from rsl_rl.storage import RolloutStorage
from rsl_rl.utils import resolve_callable, resolve_obs_groups
from tensordict import TensorDict

from morse.integrations.rsl_rl.config import MorseConfig

#: Keys of ``cfg["algorithm"]`` that are not the algorithm's constructor arguments.
NOT_ARGUMENTS = ("class_name", "morse", "share_cnn_encoders")


def construct(obs: TensorDict, env: Any, cfg: dict, device: str) -> Any:
    """Actor, critic (K outputs for ``critic="k-head"``), storage and algorithm from a runner config.

    The same steps and the same random draws as rsl-rl's ``PPO.construct_algorithm`` (actor, then critic),
    so at a given seed the networks start where plain PPO's would. ``cfg`` is left as it was, except
    ``cfg["obs_groups"]`` (resolved, as rsl-rl does).

    Args:
        obs: The env's first observations (``TensorDict [N]``).
        env: The env; must name its reward components (``reward_term_names``, as :class:`MorseVecEnv`).
        cfg: The runner config; ``cfg["algorithm"]["morse"]`` holds :class:`MorseConfig`'s fields.
        device: Where the networks and storage live.

    Raises:
        ValueError: The env does not name its reward components.
    """
    names = getattr(env, "reward_term_names", None)
    if names is None:
        raise ValueError(
            f"MorsePPO: the env {type(env).__name__} has no reward_term_names; wrap it in "
            f"morse.integrations.rsl_rl.MorseVecEnv(env, ...) so that its steps carry extras['reward_terms']"
        )
    alg = cfg["algorithm"]
    mcfg = MorseConfig.from_dict(alg.get("morse"))
    alg_class = resolve_callable(alg["class_name"])
    actor_cfg, critic_cfg = copy.deepcopy(cfg["actor"]), copy.deepcopy(cfg["critic"])
    actor_class = resolve_callable(actor_cfg.pop("class_name"))
    critic_class = resolve_callable(critic_cfg.pop("class_name"))
    cfg["obs_groups"] = resolve_obs_groups(obs, cfg["obs_groups"], ["actor", "critic"])
    actor = actor_class(obs, cfg["obs_groups"], "actor", env.num_actions, **actor_cfg).to(device)
    if alg.get("share_cnn_encoders"):
        critic_cfg["cnns"] = actor.cnns
    out = len(names) if mcfg.critic == "k-head" else 1
    critic = critic_class(obs, cfg["obs_groups"], "critic", out, **critic_cfg).to(device)
    storage = RolloutStorage("rl", env.num_envs, cfg["num_steps_per_env"], obs, [env.num_actions], device)
    algorithm = alg_class(
        actor,
        critic,
        storage,
        reward_term_names=names,
        morse=mcfg,
        total_iterations=cfg.get("max_iterations"),
        env=env,
        device=device,
        **{k: v for k, v in alg.items() if k not in NOT_ARGUMENTS},
        multi_gpu_cfg=cfg.get("multi_gpu"),
    )
    algorithm.compile(cfg.get("torch_compile_mode"))
    return algorithm
