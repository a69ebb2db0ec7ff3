"""The terms, goals and observations of the YAM reach and lift tasks (:mod:`morse.envs.yam`): the paper's
Reach-Franka and Lift-Franka rows (``tab:definition``), batched over N envs in NumPy.

Every term carries its sign (a penalty is a negative value), so that Isaac Lab's weights are positive; the
env multiplies the terms by the control step ``dt``, as Isaac Lab's and mjlab's reward managers do.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The Reach-Franka row's four terms.
REACH_TERMS = ("position_error", "position_fine", "orientation_error", "action_rate")
#: The Lift-Franka row's five terms.
LIFT_TERMS = ("reaching_object", "lifting_object", "object_goal", "object_goal_fine", "action_rate")
#: The rows' weights (Isaac Lab's ``Isaac-Reach-Franka-v0`` and ``Isaac-Lift-Cube-Franka-IK-Rel-v0``), as
#: magnitudes: the terms carry the penalties' signs.
ISAAC_SCALES = {
    "reach": {"position_error": 0.2, "position_fine": 0.1, "orientation_error": 0.1, "action_rate": 1e-4},
    "lift": {
        "reaching_object": 1.0,
        "lifting_object": 15.0,
        "object_goal": 16.0,
        "object_goal_fine": 5.0,
        "action_rate": 1e-4,
    },
}


@dataclass(frozen=True)
class TermParams:
    """The table's term constants.

    Attributes:
        fine_std: Reach's fine-grained position reward ``1 - tanh(d / std)``, m.
        reach_std: Lift's reaching reward ``1 - tanh(|p_obj - p_ee| / std)``, m.
        lift_height: Lift's ``lift = 1{z_obj > h}``, m.
        goal_std: Lift's goal tracking ``lift (1 - tanh(|p* - p_obj| / std))``, m.
        goal_fine_std: Lift's fine-grained goal tracking, m.
    """

    fine_std: float = 0.1
    reach_std: float = 0.1
    lift_height: float = 0.04
    goal_std: float = 0.3
    goal_fine_std: float = 0.05


def quat_error(q: np.ndarray, q_goal: np.ndarray) -> np.ndarray:
    """Rotation angle between unit quaternions ``[N, 4]`` (``w, x, y, z``), rad ``[N]`` in ``[0, pi]``
    (Isaac Lab's ``quat_error_magnitude``)."""
    dot = np.abs(np.sum(q * q_goal, axis=1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def action_rate(a: np.ndarray, prev: np.ndarray) -> np.ndarray:
    """``-|a_t - a_{t-1}|^2``, ``[N]``."""
    return -np.sum(np.square(a - prev), axis=1)


def reach_terms(
    ee_pos: np.ndarray,
    ee_quat: np.ndarray,
    goal_pos: np.ndarray,
    goal_quat: np.ndarray,
    a: np.ndarray,
    prev: np.ndarray,
    p: TermParams,
) -> dict[str, np.ndarray]:
    """Reach's raw terms ``[N]`` each (before ``dt``), by :data:`REACH_TERMS` name.

    Args:
        ee_pos: Grasp-site position ``[N, 3]``, m. ee_quat: its orientation ``[N, 4]``.
        goal_pos: Goal position ``[N, 3]``. goal_quat: goal orientation ``[N, 4]``.
        a: This step's action ``[N, A]``. prev: the last step's.
        p: Constants.
    """
    d = np.linalg.norm(ee_pos - goal_pos, axis=1)
    return {
        "position_error": -d,
        "position_fine": 1.0 - np.tanh(d / p.fine_std),
        "orientation_error": -quat_error(ee_quat, goal_quat),
        "action_rate": action_rate(a, prev),
    }


def lift_terms(
    ee_pos: np.ndarray,
    obj_pos: np.ndarray,
    goal_pos: np.ndarray,
    a: np.ndarray,
    prev: np.ndarray,
    p: TermParams,
) -> dict[str, np.ndarray]:
    """Lift's raw terms ``[N]`` each (before ``dt``), by :data:`LIFT_TERMS` name.

    Args:
        ee_pos: Grasp-site position ``[N, 3]``, m. obj_pos: the cube's centre. goal_pos: the cube's goal.
        a: This step's action ``[N, A]``. prev: the last step's.
        p: Constants.
    """
    lift = (obj_pos[:, 2] > p.lift_height).astype(np.float64)
    to_goal = np.linalg.norm(goal_pos - obj_pos, axis=1)
    return {
        "reaching_object": 1.0 - np.tanh(np.linalg.norm(obj_pos - ee_pos, axis=1) / p.reach_std),
        "lifting_object": lift,
        "object_goal": lift * (1.0 - np.tanh(to_goal / p.goal_std)),
        "object_goal_fine": lift * (1.0 - np.tanh(to_goal / p.goal_fine_std)),
        "action_rate": action_rate(a, prev),
    }


@dataclass(frozen=True)
class GoalParams:
    """Goal and object sampling.

    Attributes:
        reach_joint_range: Reach's goal is the grasp-site pose at joint positions ``home + U(-r, r)`` (per
            arm joint, rad, clipped to 90 % of each joint's range: mjlab's soft limits), so that every goal
            pose is reachable; draws whose site lies below ``reach_min_height`` are redrawn.
        reach_min_height: Lowest goal height, m.
        cube_x, cube_y, cube_z: Lift's cube start position ranges, m (mjlab's ``ObjectPoseRangeCfg``; yaw
            ``U(-pi, pi)``).
        goal_x, goal_y, goal_z: Lift's cube goal ranges, m (mjlab's ``TargetPositionRangeCfg``).
    """

    reach_joint_range: tuple[float, ...] = (1.0, 0.5, 0.5, 0.6, 0.6, 1.0)
    reach_min_height: float = 0.08
    cube_x: tuple[float, float] = (0.3, 0.35)
    cube_y: tuple[float, float] = (-0.1, 0.1)
    cube_z: tuple[float, float] = (0.02, 0.05)
    goal_x: tuple[float, float] = (0.3, 0.5)
    goal_y: tuple[float, float] = (-0.2, 0.2)
    goal_z: tuple[float, float] = (0.2, 0.4)


def yaw_quat(yaw: float) -> np.ndarray:
    """The unit quaternion ``[4]`` of a rotation by ``yaw`` about z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def reach_observation(
    q_rel: np.ndarray, qd: np.ndarray, goal_pos: np.ndarray, goal_quat: np.ndarray, last_action: np.ndarray
) -> np.ndarray:
    """Reach's observation ``[N, 25]`` (Isaac Lab's reach terms): arm joint positions relative to home,
    joint velocities, the goal pose (position and quaternion in the world frame, whose origin is under the
    base), the last action."""
    return np.concatenate([q_rel, qd, goal_pos, goal_quat, last_action], axis=1)


def lift_observation(
    q_rel: np.ndarray,
    qd: np.ndarray,
    ee_pos: np.ndarray,
    obj_pos: np.ndarray,
    goal_pos: np.ndarray,
    last_action: np.ndarray,
) -> np.ndarray:
    """Lift's observation ``[N, 29]`` (mjlab's lift actor terms, without their noise): arm and finger joint
    positions relative to home, their velocities, the grasp site to the cube, the cube to its goal, the
    last action."""
    return np.concatenate([q_rel, qd, obj_pos - ee_pos, goal_pos - obj_pos, last_action], axis=1)
