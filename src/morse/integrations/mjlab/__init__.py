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

try:
    import mjlab.tasks  # noqa: F401  (registers the shipped tasks)
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise ImportError(
        "morse.integrations.mjlab needs mjlab (pip install 'morse-rl[mjlab]'); mjlab pins mujoco~=3.11, so "
        "install it in a venv of its own: make setup-mjlab"
    ) from exc

from morse.integrations.mjlab.env import MjlabVecEnv
from morse.integrations.mjlab.factory import LEVELS, task
from morse.integrations.mjlab.terms import RewardTerms, SuccessFn, VelocityCriteria, oracle_weights
from morse.integrations.rsl_rl.env import EpisodeStats

__all__ = [
    "LEVELS",
    "EpisodeStats",
    "MjlabVecEnv",
    "RewardTerms",
    "SuccessFn",
    "VelocityCriteria",
    "oracle_weights",
    "task",
]
