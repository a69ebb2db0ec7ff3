"""Declare your own task and let MORSE learn its reward weights.

Run:  python examples/custom_task.py          (or: morse train examples/custom_task.py:build --steps 200000)
"""

from __future__ import annotations

import gymnasium as gym

import morse


def build() -> morse.Task:
    """CartPole that must survive 100 steps and end left of x = -0.3, from three dense heuristics."""
    return morse.Task(
        name="cartpole-left",
        make_env=lambda: gym.make("CartPole-v1", max_episode_steps=100),
        terms={
            "alive": lambda obs, act, next_obs, info: 1.0,
            "left": lambda obs, act, next_obs, info: float(next_obs[0] < -0.3),
            "upright": lambda obs, act, next_obs, info: -abs(float(next_obs[2])),
        },
        success=lambda ep: ep.length == 100 and not ep.terminated and ep.next_obs[0] < -0.3,
        bounds=(0.0, 1.0),
        defaults={
            "algo": "reinforce",
            "n_envs": 10,
            "n_steps": 100,
            "episode_steps": 100,
            "explore_every": 25,
        },
    )


if __name__ == "__main__":
    result = morse.train(build(), method="morse", total_steps=200_000, seed=0, out="runs/cartpole-left",
                         progress=True)
    print("weights:", {k: round(v, 3) for k, v in result.weights.items()})
    print("success rate:", result.success_rate)
