"""Batched stepping of Gymnasium's v5 locomotion envs (Hopper, Walker2d, HalfCheetah), identical to ``step``.

``env.step`` of these envs spends about as long in Python (health check, observation, reward, info, the
wrappers) as in the simulator. :class:`BatchedLocomotion` steps N such envs with one MuJoCo call per env
(``mj_step`` with ``nstep = frame_skip``, then ``mj_rnePostConstraint``, as ``MujocoEnv`` does) and computes
observations, rewards, termination, the ``TimeLimit`` truncation and the info dicts for all N at once with
NumPy. Every number is bit-identical to ``env.step`` (tests/envs/test_batched_mujoco.py checks obs, reward,
flags and info over many episodes); resets still go through the env, so its seeding and noise are its own.

It applies only where that identity is known to hold: the env's unwrapped class is exactly one of the three
v5 classes, it does not render, its only wrappers are ``TimeLimit`` / ``OrderEnforcing`` /
``PassiveEnvChecker``, and NumPy >= 2 (whose scalar promotion rules make the vectorised float32 control
cost equal to the env's scalar one). :func:`batched_or_none` returns None otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

StepResult = tuple[Any, float, bool, bool, dict]

_ALLOWED_WRAPPERS = ("TimeLimit", "OrderEnforcing", "PassiveEnvChecker")


def _kind(env: gym.Env) -> str | None:
    try:
        from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
        from gymnasium.envs.mujoco.hopper_v5 import HopperEnv
        from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv
    except ImportError:  # no mujoco installed
        return None
    kinds = {HopperEnv: "hopper", Walker2dEnv: "walker2d", HalfCheetahEnv: "halfcheetah"}
    return kinds.get(type(env.unwrapped))


def _max_steps(env: gym.Env) -> int | None:
    """The TimeLimit's limit (None without one).

    Raises:
        LookupError: A wrapper other than TimeLimit / OrderEnforcing / PassiveEnvChecker (named).
    """
    limit = None
    e = env
    while isinstance(e, gym.Wrapper):
        name = type(e).__name__
        if name not in _ALLOWED_WRAPPERS:
            raise LookupError(name)
        if name == "TimeLimit":
            limit = int(e._max_episode_steps)
        e = e.env
    return limit


def batched_or_none(envs: Sequence[gym.Env]) -> BatchedLocomotion | None:
    """A :class:`BatchedLocomotion` over ``envs`` when all are supported and alike, else None."""
    if not envs or int(np.__version__.split(".")[0]) < 2:
        return None
    kinds = {_kind(e) for e in envs}
    if len(kinds) != 1 or None in kinds:
        return None
    try:
        limits = {_max_steps(e) for e in envs}
    except LookupError:
        return None
    if len(limits) != 1 or any(e.unwrapped.render_mode is not None for e in envs):
        return None
    return BatchedLocomotion(list(envs), kinds.pop(), limits.pop())


class BatchedLocomotion:
    """N alike Hopper-v5 / Walker2d-v5 / HalfCheetah-v5 envs stepped together (see the module docstring).

    Args:
        envs: The (wrapped) envs; their simulators are stepped in place.
        kind: ``hopper``, ``walker2d`` or ``halfcheetah``.
        max_episode_steps: The TimeLimit's limit (None: no limit).
    """

    def __init__(self, envs: list[gym.Env], kind: str, max_episode_steps: int | None) -> None:
        import mujoco  # present: the envs are MuJoCo envs

        self._mj = mujoco
        self.envs, self.kind, self.max_steps = envs, kind, max_episode_steps
        self.raw = [e.unwrapped for e in envs]
        u = self.raw[0]
        self.models = [r.model for r in self.raw]
        self.datas = [r.data for r in self.raw]
        self.frame_skip = int(u.frame_skip)
        self.dt = u.dt
        self.exclude_x = bool(u._exclude_current_positions_from_observation)
        self.forward_w = u._forward_reward_weight
        self.ctrl_w = u._ctrl_cost_weight
        self.init_z = np.array([r.init_qpos[1] for r in self.raw])
        self.elapsed = np.zeros(len(envs), dtype=np.int64)
        if kind != "halfcheetah":
            self.healthy_reward = u._healthy_reward
            self.terminate = bool(u._terminate_when_unhealthy)
            self.z_range = u._healthy_z_range
            self.angle_range = u._healthy_angle_range
            self.state_range = u._healthy_state_range if kind == "hopper" else None

    def reset(self, i: int, seed: int | None = None) -> tuple[Any, dict]:
        self.elapsed[i] = 0
        return self.envs[i].reset(seed=seed)

    def _healthy(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        z, angle = qpos[:, 1], qpos[:, 2]
        ok = (self.z_range[0] < z) & (z < self.z_range[1])
        ok &= (self.angle_range[0] < angle) & (angle < self.angle_range[1])
        if self.state_range is not None:
            state = np.concatenate([qpos, qvel], axis=1)[:, 2:]
            lo, hi = self.state_range
            ok &= np.all((lo < state) & (state < hi), axis=1)
        return ok

    def step(self, actions: np.ndarray) -> list[StepResult]:
        """``env_i.step(actions[i])`` for every env, as ``[(obs, reward, terminated, truncated, info)]``.

        Raises:
            ValueError: ``actions`` is not ``[N, nu]``.
        """
        a = np.asarray(actions)
        nu = self.models[0].nu
        if a.shape != (len(self.envs), nu):
            raise ValueError(f"actions must have shape {(len(self.envs), nu)}, got {a.shape}")
        x_before = np.array([d.qpos[0] for d in self.datas])
        for m, d, ai in zip(self.models, self.datas, a, strict=True):
            d.ctrl[:] = ai
            self._mj.mj_step(m, d, nstep=self.frame_skip)
            self._mj.mj_rnePostConstraint(m, d)
        qpos = np.stack([d.qpos for d in self.datas])
        qvel = np.stack([d.qvel for d in self.datas])
        x_after = qpos[:, 0]
        x_vel = (x_after - x_before) / self.dt
        cheetah = self.kind == "halfcheetah"
        vel = qvel if cheetah else np.clip(qvel, -10, 10)
        obs = np.concatenate([qpos[:, 1:] if self.exclude_x else qpos, vel], axis=1)
        forward = self.forward_w * x_vel
        ctrl = [self.ctrl_w * s for s in np.sum(np.square(a), axis=1)]  # float32 scalars, as the env's
        self.elapsed += 1
        trunc = self.elapsed >= self.max_steps if self.max_steps is not None else np.zeros(len(a), bool)
        if not cheetah:
            healthy = self._healthy(qpos, qvel)
            z_dist = qpos[:, 1] - self.init_z
        out: list[StepResult] = []
        for i in range(len(a)):
            info = {"x_position": x_after[i], "x_velocity": x_vel[i], "reward_forward": forward[i]}
            info["reward_ctrl"] = -ctrl[i]
            if cheetah:
                out.append((obs[i], forward[i] - ctrl[i], False, bool(trunc[i]), info))
                continue
            h = bool(healthy[i])
            survive = h * self.healthy_reward
            info["z_distance_from_origin"] = z_dist[i]
            info["reward_survive"] = survive
            term = (not h) and self.terminate
            out.append((obs[i], forward[i] + survive - ctrl[i], term, bool(trunc[i]), info))
        return out
