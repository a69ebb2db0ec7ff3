"""Classic-control tasks with 200-step episodes: ``pendulum-mo`` and ``cartpole-balance``.

Cheap tasks on which a converged PPO reaches high success, for checking that our PPO learns what
Stable-Baselines3's PPO learns from the same shaped reward (``morse bench ppo-vs-sb3 --task ...``). Both
have oracle weights under which the shaped reward is the Gymnasium env's own reward (or a mild refinement
of it) and success tests that do not read the reward. Thresholds are calibrated on deterministic rollouts
of SB3 PPO trained on the oracle reward (``results/ppo_parity/``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from morse.tasks.task import Episode, Task

EPISODE_STEPS = 200

# ------------------------------------------------------------------------------------------------ pendulum

#: Success: ``|theta| <= PENDULUM_ANGLE`` (rad) at each of the last ``PENDULUM_HOLD`` states of the episode.
PENDULUM_ANGLE = 0.1
PENDULUM_HOLD = 100
#: Pendulum-v1's cost ``theta^2 + 0.1 theta_dot^2 + 0.001 u^2`` as term weights.
PENDULUM_ORACLE = {"angle": 1.0, "velocity": 0.1, "torque": 0.001}


def _theta(obs: np.ndarray) -> float | np.ndarray:
    """Pole angle in ``[-pi, pi]`` (0 = upright) from Pendulum's ``(cos, sin, theta_dot)`` observation."""
    return np.arctan2(obs[..., 1], obs[..., 0])


def make_pendulum() -> gym.Env:
    return gym.make("Pendulum-v1", max_episode_steps=EPISODE_STEPS, disable_env_checker=True)


def _angle(obs: np.ndarray, action: Any, next_obs: np.ndarray, info: dict) -> float:
    return -(float(_theta(obs)) ** 2)


def _velocity(obs: np.ndarray, action: Any, next_obs: np.ndarray, info: dict) -> float:
    return -(float(obs[2]) ** 2)


def _torque(obs: np.ndarray, action: Any, next_obs: np.ndarray, info: dict) -> float:
    u = float(np.asarray(action).reshape(-1)[0])
    return -(u**2)


def _pendulum_reward(obs: np.ndarray, action: Any, next_obs: np.ndarray, info: dict) -> float:
    return sum(
        w * fn(obs, action, next_obs, info) for fn, w in ((_angle, 1.0), (_velocity, 0.1), (_torque, 0.001))
    )


def pendulum_success(ep: Episode) -> bool:
    """All 200 steps, and ``|theta| <= PENDULUM_ANGLE`` at each of the last ``PENDULUM_HOLD`` states."""
    if ep.length < EPISODE_STEPS or ep.terminated:
        return False
    states = np.concatenate([ep.obs[1:], ep.next_obs[None]])[-PENDULUM_HOLD:]
    return bool(np.all(np.abs(_theta(states)) <= PENDULUM_ANGLE))


def pendulum_task(bounds: tuple[float, float] = (0.0, 1.0), single_term: bool = False) -> Task:
    """``pendulum-mo``: Pendulum-v1, 200 steps (its own limit), swing up and hold the pole upright.

    Terms (each on the state *before* the step and the applied torque, as Pendulum-v1 computes its cost):

    * ``angle``: ``-theta^2``, ``theta`` in ``[-pi, pi]``, 0 upright;
    * ``velocity``: ``-theta_dot^2``;
    * ``torque``: ``-u^2``, ``u`` the torque clipped to ``[-2, 2]``.

    Oracle weights ``angle 1, velocity 0.1, torque 0.001`` (task 0): the shaped reward is exactly
    Pendulum-v1's reward (up to the float32 observation the terms read). The three parts differ in scale by
    orders of magnitude (per-episode sums of a random policy about -950, -1800 and -350 before weighting),
    which is what a K-head critic that regresses raw per-term returns must cope with. ``single_term=True``
    (task ``pendulum-mo-single``) gives the same reward as one term ``reward`` (oracle weight 1): the
    diagnostic that separates "the K-head critic" from "the rest of PPO".

    Success: the episode runs its 200 steps and ``|theta| <= 0.1`` rad (5.7 degrees) at each of its last
    100 states. From the statistics of deterministic rollouts of SB3 PPO trained on the oracle reward
    (default layout, seed 0; 100 episodes at 100k, 200k, 300k and 400k steps): the largest ``|theta|`` over
    the last 100 states was at most 0.022 rad in every episode (success 1.00 from 100k steps on), so the
    threshold leaves a factor 4.5 of margin while a policy that settles a few degrees off upright fails it.

    Defaults: PPO, 16 envs x 256 steps (episodes persist across rollouts), minibatch 256, 10 epochs,
    lr 1e-3 and gamma 0.9 (RL Zoo's Pendulum values), 400k steps.

    Args:
        bounds: Box of every weight.
        single_term: One term ``reward`` (Pendulum-v1's reward) instead of its three parts.
    """
    terms = (
        {"reward": _pendulum_reward}
        if single_term
        else {"angle": _angle, "velocity": _velocity, "torque": _torque}
    )
    return Task(
        name="pendulum-mo-single" if single_term else "pendulum-mo",
        make_env=make_pendulum,
        terms=terms,
        success=pendulum_success,
        bounds=bounds,
        oracle={"reward": 1.0} if single_term else dict(PENDULUM_ORACLE),
        description=(
            f"Pendulum-v1, {EPISODE_STEPS} steps: |theta| <= {PENDULUM_ANGLE} over the last {PENDULUM_HOLD}"
        ),
        defaults={
            "algo": "ppo",
            "n_envs": 16,
            "n_steps": 256,
            "persistent_episodes": True,
            "total_steps": 400_000,
            "episode_steps": EPISODE_STEPS,
            "ppo_config": {"batch_size": 256, "n_epochs": 10, "lr": 1e-3, "gamma": 0.9},
        },
    )


# ------------------------------------------------------------------------------------------------ cartpole

#: Success: survive all 200 steps with ``|x| <= CARTPOLE_X`` at every state.
CARTPOLE_X = 0.5
CARTPOLE_ORACLE = {"alive": 1.0, "upright": 1.0, "centre": 0.1}


def make_cartpole() -> gym.Env:
    return gym.make("CartPole-v1", max_episode_steps=EPISODE_STEPS, disable_env_checker=True)


def _alive(obs: np.ndarray, action: Any, next_obs: np.ndarray, info: dict) -> float:
    return 1.0


def _upright(obs: np.ndarray, action: Any, next_obs: np.ndarray, info: dict) -> float:
    return -(float(next_obs[2]) ** 2)


def _centre(obs: np.ndarray, action: Any, next_obs: np.ndarray, info: dict) -> float:
    return -(float(next_obs[0]) ** 2)


def cartpole_success(ep: Episode) -> bool:
    """All 200 steps without falling, and ``|x| <= CARTPOLE_X`` at every state after a step."""
    if ep.length < EPISODE_STEPS or ep.terminated:
        return False
    xs = np.concatenate([ep.obs[1:, 0], [ep.next_obs[0]]])
    return bool(np.all(np.abs(xs) <= CARTPOLE_X))


def cartpole_balance_task(bounds: tuple[float, float] = (0.0, 1.0)) -> Task:
    """``cartpole-balance``: CartPole-v1, 200-step episodes (CartPole-v0's limit), balance near the centre.

    Terms (on the state after the step):

    * ``alive``: +1 per step (CartPole's own reward; the env terminates when the pole falls past 12 degrees
      or the cart leaves ``|x| <= 2.4``);
    * ``upright``: ``-theta^2`` (rad);
    * ``centre``: ``-x^2``.

    Oracle weights ``alive 1, upright 1, centre 0.1`` (task 0): CartPole's reward plus small pulls towards
    upright and centre; ``alive`` dominates (per-episode sum 200 against fractions of 1 for the others).

    Success: survives all 200 steps with ``|x| <= 0.5`` at every state (the env allows 2.4). From the
    statistics of deterministic rollouts of SB3 PPO trained on the oracle reward (default layout, seed 0;
    100 episodes each): the largest ``|x|`` of an episode had 95th percentiles 0.89, 0.46, 0.18 and 0.32 at
    53k, 106k, 160k and 213k steps (all episodes survived): a policy converged by the default 200k budget
    keeps the cart within 0.5 in >= 95 % of episodes; one that only balances drifts beyond it.

    Defaults: PPO, 16 envs x 256 steps (episodes persist across rollouts), minibatch 256, 10 epochs,
    lr 3e-4, gamma 0.99, 200k steps.

    Args:
        bounds: Box of every weight.
    """
    return Task(
        name="cartpole-balance",
        make_env=make_cartpole,
        terms={"alive": _alive, "upright": _upright, "centre": _centre},
        success=cartpole_success,
        bounds=bounds,
        oracle=dict(CARTPOLE_ORACLE),
        description=f"CartPole-v1, {EPISODE_STEPS} steps: survive with |x| <= {CARTPOLE_X} throughout",
        defaults={
            "algo": "ppo",
            "n_envs": 16,
            "n_steps": 256,
            "persistent_episodes": True,
            "total_steps": 200_000,
            "episode_steps": EPISODE_STEPS,
            "ppo_config": {"batch_size": 256, "n_epochs": 10, "lr": 3e-4},
        },
    )
