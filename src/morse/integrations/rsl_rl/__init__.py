"""MORSE inside rsl-rl (``pip install 'morse-rl[rsl-rl]'``): ``MorsePPO`` and ``MorseVecEnv``.

rsl-rl's ``OnPolicyRunner`` resolves ``algorithm.class_name`` with ``resolve_callable`` and calls the
class's ``construct_algorithm(obs, env, cfg, device)``; :class:`MorsePPO` plugs in there. The env reports
the reward components of each step through :class:`MorseVecEnv` (``extras["reward_terms"] [N, K]``,
``K = 1 + n``: the task's success, then the ``n`` heuristic terms, by default read from an Isaac Lab /
mjlab ``RewardManager``). ``MorsePPO`` trains rsl-rl's actor-critic on the shaped reward ``w(s) . R`` and,
after each iteration's update, runs MORSE's outer loop: the hypergradient weight step, the exploration
trigger, jumps with a policy reset and the best-point memory. Its checkpoint is rsl-rl's plus
``morse_state_dict``; ``runner.load`` resumes both.

What an Isaac Lab / mjlab user changes (the runner, the env and the task stay as they are)::

    from morse.integrations.rsl_rl import MorseVecEnv

    env = RslRlVecEnvWrapper(gym.make(task_id, cfg=env_cfg))       # as before
    env = MorseVecEnv(                                              # new: the per-term rewards + success
        env,
        success=lambda ep: ep.time_out & (ep.term_mean("track_lin_vel_xy_exp") > 0.8 * env.unwrapped.step_dt),
    )
    train_cfg = agent_cfg.to_dict()                                 # Isaac Lab (mjlab: dataclasses.asdict)
    train_cfg["algorithm"]["class_name"] = "morse.integrations.rsl_rl:MorsePPO"   # was "PPO"
    train_cfg["algorithm"]["morse"] = {"method": "morse", "critic": "k-head", "explore_every": 25}
    runner = OnPolicyRunner(env, train_cfg, log_dir, device=agent_cfg.device)
    runner.learn(agent_cfg.max_iterations)
    runner.alg.finish()                                             # back to the best point seen

The components of a RewardManager are ``sign(weight) * term * dt``, so the configured weight magnitudes
(:meth:`MorseVecEnv.configured_weights`) reproduce the env's own reward: ``method="oracle"`` trains on it.
The terms with weight 0 are never computed by the manager; leave them out or give them a weight.
Not supported: recurrent actors, rsl-rl's RND and symmetry extensions, multi-GPU training.
"""

from morse.utils.optional import require

require("rsl_rl", "rsl-rl", "morse.integrations.rsl_rl")

from morse.integrations.rsl_rl.config import MorseConfig  # noqa: E402
from morse.integrations.rsl_rl.env import (  # noqa: E402
    REWARD_TERMS_KEY,
    EpisodeStats,
    MorseVecEnv,
    RewardManagerTerms,
)
from morse.integrations.rsl_rl.objectives import Rollout, RslObjectives  # noqa: E402
from morse.integrations.rsl_rl.ppo import MorsePPO  # noqa: E402

__all__ = [
    "REWARD_TERMS_KEY",
    "EpisodeStats",
    "MorseConfig",
    "MorsePPO",
    "MorseVecEnv",
    "RewardManagerTerms",
    "Rollout",
    "RslObjectives",
]
