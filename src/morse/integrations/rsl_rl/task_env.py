"""``TaskVecEnv``: a morse Task as an rsl-rl ``VecEnv`` (for ``morse train --algo rsl-rl``).

rsl-rl's ``OnPolicyRunner`` steps an env that returns ``(TensorDict obs, rewards [N], dones [N], extras)``;
a morse task steps as a :class:`morse.tasks.vec_env.VecEnv` (its own, or the Gymnasium path). This adapter
steps the task's VecEnv and reports what :class:`~morse.integrations.rsl_rl.MorsePPO` reads: the reward
components ``extras["reward_terms"] [N, K]`` (column 0 ``R_task``: 1 on the step that ends a successful
episode; then the task's terms), ``extras["time_outs"]`` (rsl-rl's time-limit bootstrap) and
``reward_term_names``. Episodes persist across rollouts; each env's first reset is seeded from the run's
seed and its index, later ones by the VecEnv's automatic resets.

The ``rewards`` it returns are for rsl-rl's logger only (``MorsePPO`` shapes its own from the components):
the terms weighted by the task's Oracle where it has one, else their plain sum.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from morse.inner.env_factory import build_vec_env
from morse.integrations.rsl_rl.env import REWARD_TERMS_KEY, TASK
from morse.tasks.task import Task, TaskError


def first_reset_seeds(seed: int, n: int) -> list[int]:
    """The seeds of the ``n`` envs' first resets, from ``(seed, index)``."""
    return [int(np.random.SeedSequence([seed, 0, i]).generate_state(1)[0]) for i in range(n)]


class TaskVecEnv(VecEnv):
    """A task's VecEnv of ``num_envs`` envs as an rsl-rl VecEnv (see the module docstring).

    Args:
        task: The task (continuous actions: rsl-rl's actors are Gaussian).
        num_envs: Parallel envs.
        seed: Seeds the envs' first resets.
        device: Where the observations and rewards live.

    Raises:
        TaskError: The task's actions are not a Box.
    """

    def __init__(self, task: Task, num_envs: int, seed: int, device: str | torch.device = "cpu") -> None:
        self.task = task
        self.env = build_vec_env(task, num_envs, seed, torch.device(device))
        space = self.env.action_space
        if not isinstance(space, spaces.Box):
            raise TaskError(
                f"task {task.name!r}: --algo rsl-rl needs continuous (Box) actions, the task has "
                f"{type(space).__name__}; use --algo ppo"
            )
        self.num_envs = int(num_envs)
        self.num_actions = int(np.prod(space.shape))
        # rsl-rl reads it only for ``learn(init_at_random_ep_len=True)``, which the morse driver never asks.
        self.max_episode_length = self.env.max_episode_steps or 0
        self.device = torch.device(device)
        self.cfg: dict[str, Any] = {}
        self.term_names: tuple[str, ...] = tuple(task.term_names)
        self.reward_term_names: tuple[str, ...] = (TASK, *self.term_names)
        oracle = task.oracle
        weights = [1.0] * len(self.term_names) if oracle is None else [oracle[n] for n in self.term_names]
        self._log_weights = torch.tensor(weights, dtype=torch.float32, device=self.device)
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        # Successes of the episodes ended since the last take_ended() (bounded: a runner that never takes
        # them must not grow it without end).
        self._ended: deque[bool] = deque(maxlen=1_000_000)
        self._obs = self.env.reset(first_reset_seeds(seed, self.num_envs)).to(self.device)

    def take_ended(self) -> list[bool]:
        """Successes of the episodes that ended since the last call (for the run's metrics rows)."""
        out = list(self._ended)
        self._ended.clear()
        return out

    def configured_weights(self) -> dict[str, float] | None:
        """The task's Oracle weights (``method="oracle"`` trains on them), or None."""
        return None if self.task.oracle is None else dict(self.task.oracle)

    def get_observations(self) -> TensorDict:
        return TensorDict({"policy": self._obs}, batch_size=[self.num_envs])

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        step = self.env.step(actions.to(self.env.device))
        self._obs = step.obs.to(self.device)
        terms = step.terms.to(self.device, torch.float32)  # [N, K - 1]
        done = step.done.to(self.device)
        task = (step.success.to(self.device) & done).to(torch.float32)
        self.episode_length_buf = torch.where(done, 0, self.episode_length_buf + 1)
        ended = done.nonzero().reshape(-1)
        log = {}
        if ended.numel():
            log["Episode/morse_success"] = task[ended].mean()
            self._ended.extend(bool(x) for x in task[ended].tolist())
        extras = {
            "time_outs": step.truncated.to(self.device),
            REWARD_TERMS_KEY: torch.cat([task.unsqueeze(1), terms], 1),
            "log": log,
        }
        rewards = terms @ self._log_weights
        return self.get_observations(), rewards, done.long(), extras

    def state_dict(self) -> dict[str, Any] | None:
        """The episodes in progress (the VecEnv's state and the current observations), or None where the
        VecEnv cannot save them."""
        env_state = self.env.state_dict()
        if env_state is None:
            return None
        return {"env": env_state, "obs": self._obs.clone(), "length": self.episode_length_buf.clone()}

    def load_state_dict(self, state: dict[str, Any] | None) -> None:
        if state is None:
            return
        self.env.load_state_dict(state["env"])
        self._obs = state["obs"].to(self.device)
        self.episode_length_buf = state["length"].to(self.device)

    def close(self) -> None:
        self.env.close()
