"""Multi-objective CartPole (paper Sec. 4, table ``tab:definition``).

Classic CartPole dynamics (Gymnasium's ``CartPole-v1``) with 100-step episodes. The agent must survive all
100 steps *and* end with the cart right of ``x = 0.5``. Heuristic terms:

* ``survival``: +1 per step;
* ``position``: +1 when the cart is right of 0.5 after the step;
* ``interference``: -1 when the agent's action equals what a PD controller on the pole angle would do.

The interference term conflicts with survival (it punishes the stabilising action), which is what makes the
weights hard to tune: the paper's grid search over constant weights tops out near 50 % success.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from morse.tasks.task import Episode, Task

EPISODE_STEPS = 100
POSITION_THRESHOLD = 0.5
PD_GAINS = (1.0, 0.5)  # (Kp, Kd) on (pole angle, pole angular velocity)


def pd_action(obs: np.ndarray) -> int:
    """The PD stabiliser's action: push right (1) when ``Kp * theta + Kd * theta_dot > 0``."""
    kp, kd = PD_GAINS
    return int(kp * obs[2] + kd * obs[3] > 0.0)


def make_env() -> gym.Env:
    return gym.make("CartPole-v1", max_episode_steps=EPISODE_STEPS, disable_env_checker=True)


def _survival(obs: np.ndarray, action: Any, next_obs: np.ndarray, info: dict) -> float:
    return 1.0


def _position(obs: np.ndarray, action: Any, next_obs: np.ndarray, info: dict) -> float:
    return float(next_obs[0] > POSITION_THRESHOLD)


def _interference(obs: np.ndarray, action: Any, next_obs: np.ndarray, info: dict) -> float:
    return -float(int(action) == pd_action(obs))


def success(ep: Episode) -> bool:
    """Survived all 100 steps and the final cart position is beyond 0.5."""
    return ep.length >= EPISODE_STEPS and not ep.terminated and float(ep.next_obs[0]) > POSITION_THRESHOLD


def cartpole_mo_task(bounds: tuple[float, float] = (0.0, 1.0)) -> Task:
    """The registered ``cartpole-mo`` task."""
    return Task(
        name="cartpole-mo",
        make_env=make_env,
        terms={"survival": _survival, "position": _position, "interference": _interference},
        success=success,
        bounds=bounds,
        oracle=None,
        description="CartPole, 100 steps: survive and finish right of x=0.5 (paper Sec. 4)",
        defaults={
            "algo": "reinforce",
            "n_envs": 10,
            "n_steps": 100,
            "grad_every": 1,
            "explore_every": 25,
            "total_steps": 200_000,
            "episode_steps": EPISODE_STEPS,
            # A rollout is exactly one 100-step episode per env: REINFORCE sees whole episodes, none cut.
            "persistent_episodes": False,
        },
    )
