"""The 13 reward terms of mjlab's ``Mjlab-Velocity-Flat-Unitree-Go1`` (``tasks/velocity/velocity_env_cfg.py``
and ``config/go1/env_cfgs.py``, mjlab 1.6.0) as NumPy functions of a batch of ``N`` Go1 states: the
``go1-13obj`` task (:mod:`morse.envs.go1_mjlab`), beyond the paper's nine.

Every term is mjlab's function before its weight, signed so that mjlab's weights become magnitudes
(penalties are negative values), and times the control ``dt`` in the env, as mjlab's reward manager applies
it. The three terms mjlab weights 0 for the Go1 (``body_ang_vel``, ``angular_momentum``, ``air_time``) are
computed too: their weight is MORSE's to find. Conventions as :mod:`morse.envs.go1_terms`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morse.envs.go1_terms import base_velocity, projected_gravity

#: The terms in mjlab's order.
TERMS_13OBJ = (
    "track_linear_velocity",
    "track_angular_velocity",
    "upright",
    "pose",
    "body_ang_vel",
    "angular_momentum",
    "dof_pos_limits",
    "action_rate_l2",
    "air_time",
    "foot_clearance",
    "foot_swing_height",
    "foot_slip",
    "soft_landing",
)
#: mjlab's weights for the Go1, as magnitudes (the terms carry the signs).
MJLAB_SCALES = {
    "track_linear_velocity": 2.0,
    "track_angular_velocity": 2.0,
    "upright": 1.0,
    "pose": 1.0,
    "body_ang_vel": 0.0,
    "angular_momentum": 0.0,
    "dof_pos_limits": 1.0,
    "action_rate_l2": 0.1,
    "air_time": 0.0,
    "foot_clearance": 2.0,
    "foot_swing_height": 0.25,
    "foot_slip": 0.1,
    "soft_landing": 1e-5,
}


@dataclass(frozen=True)
class MjlabTermParams:
    """mjlab's term constants for the Go1.

    Attributes:
        lin_vel_std2, ang_vel_std2, upright_std2: ``std^2`` of the tracking and upright kernels.
        pose_std: Per-joint ``std`` of ``variable_posture`` as ``(hip/thigh, calf)`` for standing, walking
            and running commands.
        walking_threshold, running_threshold: Command speeds (``|v*_xy| + |w*_z|``) of the pose regimes.
        air_time_range: ``air_time`` counts feet whose current air time lies in this range, s.
        air_time_command: ``air_time`` is zero unless the command speed exceeds this.
        target_height: Foot clearance and swing-height target, m.
        foot_command: The foot terms are zero unless the command speed exceeds this.
    """

    lin_vel_std2: float = 0.25
    ang_vel_std2: float = 0.5
    upright_std2: float = 0.2
    pose_std: tuple[tuple[float, float], ...] = ((0.05, 0.1), (0.3, 0.6), (0.3, 0.6))
    walking_threshold: float = 0.05
    running_threshold: float = 1.5
    air_time_range: tuple[float, float] = (0.05, 0.5)
    air_time_command: float = 0.5
    target_height: float = 0.1
    foot_command: float = 0.05


@dataclass
class FeetState:
    """What the foot terms read at the end of a control step, ``[N, 4]`` each (feet FR, FL, RR, RL).

    Attributes:
        found: The foot touches the ground (the contact sensor of the last physics step).
        height: The foot site's height above the ground, m.
        vel_xy: The foot site's horizontal speed in the world frame, ``[N, 4, 2]``, m/s.
        force: The net contact force on the foot, N.
        first_contact: The foot touched down within the control step.
        current_air: Time since the foot left the ground, s.
    """

    found: np.ndarray
    height: np.ndarray
    vel_xy: np.ndarray
    force: np.ndarray
    first_contact: np.ndarray
    current_air: np.ndarray


def command_speed(command: np.ndarray) -> np.ndarray:
    """``|v*_xy| + |w*_z|``, ``[N]``: what mjlab's command gates compare with their thresholds."""
    return np.linalg.norm(command[:, :2], axis=1) + np.abs(command[:, 2])


def pose_std(command: np.ndarray, is_calf: np.ndarray, p: MjlabTermParams) -> np.ndarray:
    """``variable_posture``'s per-joint std ``[N, 12]`` for each env's command regime."""
    speed = command_speed(command)
    regime = (speed >= p.walking_threshold).astype(int) + (speed >= p.running_threshold).astype(int)
    table = np.array(p.pose_std)  # [3 regimes, (hip/thigh, calf)]
    return table[regime][:, is_calf.astype(int)]


def update_peaks(peak: np.ndarray, feet: FeetState) -> tuple[np.ndarray, np.ndarray]:
    """``feet_swing_height``'s peak swing heights ``[N, 4]``, grown while a foot is in the air: returns the
    peaks to score at this step's landings and the peaks carried on (reset where a foot landed)."""
    grown = np.where(feet.found == 0, np.maximum(peak, feet.height), peak)
    return grown, np.where(feet.first_contact, 0.0, grown)


def mjlab_raw_terms(
    qpos: np.ndarray,
    qvel: np.ndarray,
    action: np.ndarray,
    prev_action: np.ndarray,
    command: np.ndarray,
    feet: FeetState,
    peak: np.ndarray,
    angmom: np.ndarray,
    default_pos: np.ndarray,
    limits: np.ndarray,
    is_calf: np.ndarray,
    p: MjlabTermParams,
) -> dict[str, np.ndarray]:
    """Every term's per-step value ``[N]`` before the ``dt`` factor, by :data:`TERMS_13OBJ` name.

    Args:
        qpos: Positions ``[N, 19]``. qvel: velocities ``[N, 18]``.
        action: The step's action ``[N, 12]``. prev_action: the step before's (0 after a reset).
        command: ``(v*_x, v*_y, w*_z)`` ``[N, 3]``.
        feet: The foot readings.
        peak: The peak swing heights to score (:func:`update_peaks`), ``[N, 4]``.
        angmom: The trunk subtree's angular momentum ``[N, 3]`` (MuJoCo's ``subtreeangmom`` sensor).
        default_pos: The default joint pose ``[12]``. limits: soft joint limits ``[12, 2]``.
        is_calf: Which joints are calves ``[12]`` bool.
        p: Constants.
    """
    v_b, w_b = base_velocity(qpos, qvel)
    g_b = projected_gravity(qpos[:, 3:7])
    q = qpos[:, 7:]
    lin_err = np.sum((command[:, :2] - v_b[:, :2]) ** 2, axis=1) + v_b[:, 2] ** 2
    ang_err = (command[:, 2] - w_b[:, 2]) ** 2 + np.sum(w_b[:, :2] ** 2, axis=1)
    std = pose_std(command, is_calf, p)
    speed = command_speed(command)
    foot_on = (speed > p.foot_command).astype(np.float64)
    w_world = _rotate(qpos[:, 3:7], w_b)
    lo, hi = limits[:, 0], limits[:, 1]
    vel2 = np.sum(feet.vel_xy**2, axis=2)
    air = feet.current_air
    in_range = (air > p.air_time_range[0]) & (air < p.air_time_range[1])
    landed = feet.first_contact.astype(np.float64)
    return {
        "track_linear_velocity": np.exp(-lin_err / p.lin_vel_std2),
        "track_angular_velocity": np.exp(-ang_err / p.ang_vel_std2),
        "upright": np.exp(-np.sum(g_b[:, :2] ** 2, axis=1) / p.upright_std2),
        "pose": np.exp(-np.mean((q - default_pos) ** 2 / std**2, axis=1)),
        "body_ang_vel": -np.sum(w_world[:, :2] ** 2, axis=1),
        "angular_momentum": -np.sum(angmom**2, axis=1),
        "dof_pos_limits": -np.sum(np.clip(lo - q, 0.0, None) + np.clip(q - hi, 0.0, None), axis=1),
        "action_rate_l2": -np.sum((action - prev_action) ** 2, axis=1),
        "air_time": np.sum(in_range, axis=1) * (speed > p.air_time_command),
        "foot_clearance": -np.sum(np.abs(feet.height - p.target_height) * np.sqrt(vel2), axis=1) * foot_on,
        "foot_swing_height": -np.sum((peak / p.target_height - 1.0) ** 2 * landed, axis=1) * foot_on,
        "foot_slip": -np.sum(vel2 * (feet.found > 0), axis=1) * foot_on,
        "soft_landing": -np.sum(feet.force * landed, axis=1) * foot_on,
    }


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(q) v``: body vectors ``[N, 3]`` in the world frame."""
    w, u = q[:, :1], q[:, 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)
