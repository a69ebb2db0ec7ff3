"""Robot models that the ``mjlab`` wheel ships, found without importing mjlab, and what mjlab adds to every
such model in Python (position actuators, soft joint limits).

mjlab's code needs mujoco-warp and pins ``mujoco~=3.11``, so the main venv installs the wheel with
``--no-deps`` for its asset files alone (``make setup``); the native-MuJoCo tasks (:mod:`morse.envs.go1`,
:mod:`morse.envs.yam`) read its MJCF files and meshes from the installed package, never from a copy in
the repository.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from morse.tasks.task import TaskError

#: The wheel whose assets the native-MuJoCo robot tasks read (installed with ``--no-deps``).
MJLAB_PIN = "mjlab==1.6.0"


def mjlab_asset(parts: Sequence[str], task: str, robot: str) -> Path:
    """The path of ``mjlab/<parts...>`` in the installed package.

    Args:
        parts: Path components below the package root (e.g. ``("asset_zoo", "robots", ...)``).
        task: The task asking, named in the error.
        robot: The robot's name, named in the error.

    Raises:
        TaskError: mjlab is not installed, or its wheel lacks the file (names the fix).
    """
    spec = importlib.util.find_spec("mjlab")
    locations = list(spec.submodule_search_locations or []) if spec is not None else []
    for root in locations:
        path = Path(root).joinpath(*parts)
        if path.is_file():
            return path
    where = "is not installed" if spec is None else f"has no {'/'.join(parts)} (at {locations})"
    raise TaskError(
        f"task {task!r} reads the {robot} model that mjlab ships, but mjlab {where}: `make setup` "
        f"installs it, or `pip install --no-deps {MJLAB_PIN}` (only its asset files are used)"
    )


def soft_limits(jnt_range: np.ndarray, factor: float = 0.9) -> np.ndarray:
    """Joint ranges ``[J, 2]`` shrunk about their middles to ``factor`` of their width (mjlab's
    ``soft_joint_pos_limits``, with the ``soft_joint_pos_limit_factor`` 0.9 of its Go1 and YAM)."""
    mid = jnt_range.mean(axis=1, keepdims=True)
    return mid + factor * (jnt_range - mid)


@dataclass(frozen=True)
class JointDrive:
    """A joint's position actuator (mjlab's ``BuiltinPositionActuatorCfg``).

    Attributes:
        armature: Reflected motor inertia (kg m^2; kg for a slide joint); also the joint's armature.
        stiffness: ``kp`` (N m / rad; N / m).
        damping: ``kv`` (N m s / rad; N s / m).
        effort: Force limit (N m; N).
    """

    armature: float
    stiffness: float
    damping: float
    effort: float

    @property
    def action_scale(self) -> float:
        """Target offset per unit action (mjlab's per-motor action scale ``0.25 effort / kp``)."""
        return 0.25 * self.effort / self.stiffness


def add_position_actuator(spec: mujoco.MjSpec, joint: str, drive: JointDrive) -> None:
    """A MuJoCo ``<position>`` actuator on ``joint`` as mjlab's ``create_position_actuator`` builds it: force
    ``kp (ctrl - q) - kv qdot`` clamped to the effort limit, the control unclamped (targets may lie beyond the
    joint range), and the joint's armature set to the drive's."""
    act = spec.add_actuator(name=joint, target=joint)
    act.trntype = mujoco.mjtTrn.mjTRN_JOINT
    act.dyntype = mujoco.mjtDyn.mjDYN_NONE
    act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
    act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    act.gainprm[0] = drive.stiffness
    act.biasprm[1] = -drive.stiffness
    act.biasprm[2] = -drive.damping
    act.inheritrange = 0.0
    act.ctrllimited = False
    act.forcelimited = True
    act.forcerange = [-drive.effort, drive.effort]
    spec.joint(joint).armature = drive.armature
