"""Velocity commands, observations, heuristic terms and foot air time of the Go1 velocity task: NumPy
functions of a batch of ``N`` states (float64) and the small state holders they update.

Conventions: quaternions ``(w, x, y, z)`` world-from-body (MuJoCo's free-joint ``qpos[3:7]``); a free joint's
``qvel[0:3]`` is the trunk origin's linear velocity in the world frame and ``qvel[3:6]`` its angular velocity
in the trunk frame. The terms are the paper's A1 rows (``tab:definition``), i.e. Isaac Lab's
``LocomotionVelocityRoughEnvCfg`` rewards before their weights, signed (penalties negative) and times the
control ``dt``, as Isaac Lab's and mjlab's reward managers apply them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The 2-objective task's terms (the paper's Unitree-A1-2obj).
TERMS_2OBJ = ("track_lin_vel_xy", "action_rate")
#: The 9-objective task's terms (Unitree-A1-9obj), in the table's order.
TERMS_9OBJ = (
    "track_lin_vel_xy",
    "track_ang_vel_z",
    "lin_vel_z",
    "ang_vel_xy",
    "joint_torque",
    "joint_acc",
    "action_rate",
    "feet_air_time",
    "flat_orientation",
)
#: |weight| of each term in the table (Isaac Lab's Unitree-A1 flat scales); the Oracle before rescaling.
ISAAC_SCALES = {
    "track_lin_vel_xy": 1.5,
    "track_ang_vel_z": 0.75,
    "lin_vel_z": 2.0,
    "ang_vel_xy": 0.05,
    "joint_torque": 2e-4,
    "joint_acc": 2.5e-7,
    "action_rate": 0.01,
    "feet_air_time": 0.25,
    "flat_orientation": 2.5,
}


@dataclass(frozen=True)
class TermParams:
    """Constants of the terms.

    Attributes:
        lin_vel_sigma: ``sigma`` of ``exp(-|v*_xy - v_xy|^2 / sigma)``, (m/s)^2: Isaac Lab's and mjlab's
            ``std^2 = 0.25``.
        yaw_sigma: ``sigma`` of ``exp(-(w*_z - w_z)^2 / sigma)``, (rad/s)^2: Isaac Lab's ``0.25`` (mjlab's
            0.5 belongs to a term that also folds in ``|w_xy|^2``, here a term of its own).
        air_time_threshold: ``tau`` of ``sum_i (A_i - tau) F_i``, s (Isaac Lab: 0.5).
        air_time_command: The air-time term is zero unless ``|v*_xy| >`` this, m/s (Isaac Lab: 0.1).
    """

    lin_vel_sigma: float = 0.25
    yaw_sigma: float = 0.25
    air_time_threshold: float = 0.5
    air_time_command: float = 0.1


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ``a x b`` of ``[N, 3]`` arrays (``np.cross`` without its axis handling: far cheaper)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


def quat_rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(q)^T v``: world vectors ``[N, 3]`` in the frames of unit quaternions ``q`` ``[N, 4]``."""
    w, u = q[:, :1], -q[:, 1:]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def projected_gravity(q: np.ndarray) -> np.ndarray:
    """The unit gravity direction in the body frame, ``R^T (0, 0, -1)``, ``[N, 3]``."""
    w, x, y, z = q.T
    return -np.stack([2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)], axis=1)


def heading(q: np.ndarray) -> np.ndarray:
    """Yaw of the body x axis: ``atan2`` of its world y and x, ``[N]`` (mjlab's ``heading_w``)."""
    w, x, y, z = q.T
    return np.arctan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))


def wrap_to_pi(a: np.ndarray) -> np.ndarray:
    """Angles into ``(-pi, pi]``."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def base_velocity(qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Trunk linear and angular velocity in the trunk frame, ``([N, 3], [N, 3])`` (mjlab's
    ``root_link_lin_vel_b``, ``root_link_ang_vel_b``)."""
    return quat_rotate_inverse(qpos[:, 3:7], qvel[:, 0:3]), qvel[:, 3:6]


def observe(
    qpos: np.ndarray,
    qvel: np.ndarray,
    default_pos: np.ndarray,
    imu_pos: np.ndarray,
    action: np.ndarray,
    command: np.ndarray,
) -> np.ndarray:
    """mjlab's Go1 actor observation ``[N, 48]`` (noise-free): IMU linear velocity (3), angular velocity (3),
    projected gravity (3), joint positions relative to the default pose (12), joint velocities (12), last
    action (12), velocity command ``(v*_x, v*_y, w*_z)`` (3).

    The IMU site is fixed in the trunk with the trunk's orientation, so its velocimeter reads
    ``v_b + w_b x r_imu`` and its gyro ``w_b`` (what ``mj_forward`` would put in ``sensordata``).
    """
    v_b, w_b = base_velocity(qpos, qvel)
    v_imu = v_b + cross(w_b, np.broadcast_to(imu_pos, w_b.shape))
    return np.concatenate(
        [
            v_imu,
            w_b,
            projected_gravity(qpos[:, 3:7]),
            qpos[:, 7:] - default_pos,
            qvel[:, 6:],
            action,
            command,
        ],
        axis=1,
    )


@dataclass(frozen=True)
class CommandParams:
    """mjlab's ``UniformVelocityCommandCfg`` of the velocity task (its first curriculum stage).

    Attributes:
        lin_vel_x: ``v*_x`` range, m/s.
        lin_vel_y: ``v*_y`` range, m/s.
        ang_vel_z: ``w*_z`` range (and the clip of heading control), rad/s.
        heading: Heading-target range, rad.
        resampling_time: A command lasts ``U(lo, hi)`` s.
        rel_standing: Probability of a zero command.
        rel_heading: Probability of steering to the heading target (``w*_z`` from the heading error).
        rel_forward: Probability of a forward-only command.
        heading_stiffness: ``w*_z = stiffness * wrap(heading* - heading)``.
        forward_min: The smallest forward-only ``v*_x``, m/s.
    """

    lin_vel_x: tuple[float, float] = (-1.0, 1.0)
    lin_vel_y: tuple[float, float] = (-1.0, 1.0)
    ang_vel_z: tuple[float, float] = (-0.5, 0.5)
    heading: tuple[float, float] = (-math.pi, math.pi)
    resampling_time: tuple[float, float] = (3.0, 8.0)
    rel_standing: float = 0.1
    rel_heading: float = 0.3
    rel_forward: float = 0.2
    heading_stiffness: float = 0.5
    forward_min: float = 0.3


class Commands:
    """Velocity commands of N envs (mjlab's ``UniformVelocityCommand``), each drawn from its env's generator.

    Attributes:
        vel: ``(v*_x, v*_y, w*_z)`` ``[N, 3]``, m/s and rad/s.
        heading_target: Heading to steer to ``[N]``, rad.
        is_heading: Steering to ``heading_target`` ``[N]`` bool.
        is_standing: A zero command ``[N]`` bool.
        time_left: Time to the next redraw ``[N]``, s.
    """

    def __init__(self, n: int, p: CommandParams) -> None:
        self.p = p
        self.vel = np.zeros((n, 3))
        self.heading_target = np.zeros(n)
        self.is_heading = np.zeros(n, dtype=bool)
        self.is_standing = np.zeros(n, dtype=bool)
        self.time_left = np.zeros(n)

    def resample(self, i: int, rng: np.random.Generator) -> None:
        """A new command and duration for env ``i``."""
        p = self.p
        self.time_left[i] = rng.uniform(*p.resampling_time)
        vx, vy, wz = rng.uniform(*p.lin_vel_x), rng.uniform(*p.lin_vel_y), rng.uniform(*p.ang_vel_z)
        self.heading_target[i] = rng.uniform(*p.heading)
        self.is_heading[i] = rng.uniform() <= p.rel_heading
        self.is_standing[i] = rng.uniform() <= p.rel_standing
        if rng.uniform() <= p.rel_forward:
            vx, vy, wz = max(abs(vx), p.forward_min), 0.0, 0.0
        self.vel[i] = (vx, vy, wz)

    def update(self, idx: np.ndarray, yaw: np.ndarray) -> None:
        """Heading control and standing for envs ``idx`` at their current yaw ``[len(idx)]``."""
        p = self.p
        steer = self.is_heading[idx]
        err = wrap_to_pi(self.heading_target[idx] - yaw)
        wz = np.clip(p.heading_stiffness * err, *p.ang_vel_z)
        self.vel[idx[steer], 2] = wz[steer]
        self.vel[idx[self.is_standing[idx]]] = 0.0

    def state_dict(self) -> dict[str, np.ndarray]:
        keys = ("vel", "heading_target", "is_heading", "is_standing", "time_left")
        return {k: getattr(self, k).copy() for k in keys}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        for k, v in state.items():
            getattr(self, k)[...] = v


@dataclass
class AirTime:
    """Per-foot air and contact timers ``[N, 4]`` (s), updated every physics step as mjlab's (and Isaac Lab's)
    contact sensor does.

    Attributes:
        current_air: Time since the foot left the ground (0 while in contact).
        last_air: Length of the foot's last completed air phase.
        current_contact: Time since the foot touched down (0 while in the air).
    """

    current_air: np.ndarray
    last_air: np.ndarray
    current_contact: np.ndarray

    @classmethod
    def zeros(cls, n: int) -> AirTime:
        return cls(np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4)))

    def update(self, contact: np.ndarray, dt: float) -> None:
        """Fold in one physics step of foot contacts ``[N, 4]`` bool."""
        first_contact = (self.current_air > 0) & contact
        self.last_air = np.where(first_contact, self.current_air + dt, self.last_air)
        self.current_air = np.where(contact, 0.0, self.current_air + dt)
        self.current_contact = np.where(contact, self.current_contact + dt, 0.0)

    def first_contact(self, dt: float, abs_tol: float = 1e-6) -> np.ndarray:
        """Feet that touched down within the last control step ``dt``, ``[N, 4]`` bool."""
        return (self.current_contact > 0.0) & (self.current_contact < dt + abs_tol)

    def restart(self, idx: np.ndarray) -> None:
        for a in (self.current_air, self.last_air, self.current_contact):
            a[idx] = 0.0

    def state_dict(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k).copy() for k in ("current_air", "last_air", "current_contact")}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        for k, v in state.items():
            setattr(self, k, np.array(v, dtype=np.float64))


def raw_terms(
    qpos: np.ndarray,
    qvel: np.ndarray,
    qacc: np.ndarray,
    torque: np.ndarray,
    action: np.ndarray,
    prev_action: np.ndarray,
    command: np.ndarray,
    air_reward: np.ndarray,
    p: TermParams,
) -> dict[str, np.ndarray]:
    """Every term's per-step value ``[N]`` before the ``dt`` factor (see :data:`TERMS_9OBJ`).

    Args:
        qpos: Positions ``[N, 19]``.
        qvel: Velocities ``[N, 18]``.
        qacc: Accelerations ``[N, 18]``.
        torque: Actuator forces ``[N, 12]``, N m.
        action: The step's (clipped) action ``[N, 12]``.
        prev_action: The step before's action ``[N, 12]`` (0 after a reset).
        command: ``(v*_x, v*_y, w*_z)`` ``[N, 3]`` in the trunk frame.
        air_reward: ``sum_i (A_i - tau) F_i`` ``[N]`` (:func:`air_time_reward`).
    """
    v_b, w_b = base_velocity(qpos, qvel)
    g_b = projected_gravity(qpos[:, 3:7])
    lin_err = np.sum((command[:, :2] - v_b[:, :2]) ** 2, axis=1)
    yaw_err = (command[:, 2] - w_b[:, 2]) ** 2
    return {
        "track_lin_vel_xy": np.exp(-lin_err / p.lin_vel_sigma),
        "track_ang_vel_z": np.exp(-yaw_err / p.yaw_sigma),
        "lin_vel_z": -(v_b[:, 2] ** 2),
        "ang_vel_xy": -np.sum(w_b[:, :2] ** 2, axis=1),
        "joint_torque": -np.sum(torque**2, axis=1),
        "joint_acc": -np.sum(qacc[:, 6:] ** 2, axis=1),
        "action_rate": -np.sum((action - prev_action) ** 2, axis=1),
        "feet_air_time": air_reward,
        "flat_orientation": -np.sum(g_b[:, :2] ** 2, axis=1),
    }


def air_time_reward(air: AirTime, command: np.ndarray, dt: float, p: TermParams) -> np.ndarray:
    """Isaac Lab's ``feet_air_time``: ``sum_i (A_i - tau) F_i`` over the feet that touched down in the last
    control step (``A_i`` the air phase that ended), zero where ``|v*_xy| <= 0.1``, ``[N]``."""
    reward = np.sum((air.last_air - p.air_time_threshold) * air.first_contact(dt), axis=1)
    return reward * (np.linalg.norm(command[:, :2], axis=1) > p.air_time_command)


def tracking_error(qpos: np.ndarray, qvel: np.ndarray, command: np.ndarray) -> np.ndarray:
    """``|v*_xy - v_xy|`` (m/s) ``[N]``: the per-step error behind the tracking criterion."""
    v_b, _ = base_velocity(qpos, qvel)
    return np.linalg.norm(command[:, :2] - v_b[:, :2], axis=1)
