"""The i2rt YAM arm of mjlab's manipulation tasks, compiled for native MuJoCo: the model mjlab ships plus what
mjlab adds to it in Python.

The MJCF and its meshes come from the installed ``mjlab`` package (``mjlab/asset_zoo/robots/i2rt_yam/``,
:func:`morse.envs.mjlab_assets.mjlab_asset`). The XML has no actuators, no floor and no object;
:func:`build_model` adds, with :class:`mujoco.MjSpec`, what mjlab 1.6.0 adds (``i2rt_yam/yam_constants.py``,
``tasks/manipulation/lift_cube_env_cfg.py``, ``tasks/manipulation/config/yam/env_cfgs.py``):

* one MuJoCo ``<position>`` actuator per arm joint and one on ``left_finger`` (the right finger follows it
  through the XML's equality constraint): ``kp`` and ``kv`` from the joint's effective inertia at a 2 Hz
  natural frequency (1 Hz for the gripper) and damping ratio 2, the force clamped to the motor's effort
  limit (the gripper's crank reflected to its slide joint, at mjlab's 10 % "safe" force), the control
  unclamped; each actuated joint's armature set to its motor's reflected inertia (no gravity
  compensation: the home pose sags until the position error holds the arm, as in mjlab);
* mjlab's ``GRIPPER_ONLY_COLLISION``: only the wrist (``link6_*``) and finger geoms collide, the fingertip
  spheres with ``condim 6``, priority 1, friction ``(1, 5e-3, 5e-4)`` and ``solref (0.01, 1)``, the rest
  with ``condim 3`` and friction 0.6;
* the base 1 cm above a ground plane, and a MuJoCo ``contact`` sensor reading the net force between the
  wrist's subtree (``link_6``: wrist, fingers, camera) and the ground (mjlab's ``ee_ground_collision``);
* for the lift task, mjlab's cube: a free 4 cm box of 50 g;
* mjlab's manipulation solver options: 5 ms ``implicitfast`` steps, Newton with 10 iterations / 20
  line-search iterations, elliptic friction cones, ``impratio`` 10.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from morse.envs.mjlab_assets import JointDrive, add_position_actuator, mjlab_asset
from morse.tasks.task import TaskError

_YAM_XML = ("asset_zoo", "robots", "i2rt_yam", "xmls", "yam.xml")

#: The six arm joints, base to wrist (the reach task's actions, in this order).
ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 7))
#: The actuated gripper joint (the lift task's seventh action).
GRIPPER_JOINT = "left_finger"
#: The site whose pose the tasks track (between the fingertips).
GRASP_SITE = "grasp_site"
#: Half the cube's edge, m (mjlab's ``get_cube_spec``: 0.02).
CUBE_HALF = 0.02
CUBE_MASS = 0.05

# yam_constants.py: effective inertias, DM motors, 2 Hz (1 Hz gripper), damping ratio 2.
_EFFECTIVE_INERTIA = {
    "joint1": 0.123153,
    "joint2": 0.277411,
    "joint3": 0.232763,
    "joint4": 0.030154,
    "joint5": 0.009126,
    "joint6": 0.002868,
    "left_finger": 2.781624,
}
_DM_4340 = (0.032, 28.0)  # (reflected inertia kg m^2, effort N m)
_DM_4310 = (0.0018, 10.0)
_MOTOR = {"joint1": _DM_4340, "joint2": _DM_4340, "joint3": _DM_4340}
_ARM_FREQ = 2 * 2.0 * 3.1415926535
_GRIPPER_FREQ = 1.0 * 2.0 * 3.1415926535
_DAMPING_RATIO = 2.0
#: The crank gripper's average transmission, m / rad (71 mm of stroke over 2.7 rad of motor).
_CRANK_RATIO = 0.071 / 2.7
_GRIPPER_SAFE_FORCE = 0.1

#: mjlab's ``HOME_KEYFRAME`` joint positions (the rest are 0).
HOME = {
    "joint2": 1.047,
    "joint3": 1.05,
    "joint4": -0.9,
    "left_finger": 0.0375 / 2,
    "right_finger": -0.0375 / 2,
}
BASE_HEIGHT = 0.01


def drive_of(joint: str) -> JointDrive:
    """The drive of an arm joint or of ``left_finger``.

    Raises:
        KeyError: Not an actuated joint.
    """
    inertia = _EFFECTIVE_INERTIA[joint]
    if joint == GRIPPER_JOINT:
        armature, effort = _DM_4310[0] / _CRANK_RATIO**2, _DM_4310[1] / _CRANK_RATIO * _GRIPPER_SAFE_FORCE
        w = _GRIPPER_FREQ
    else:
        (armature, effort), w = _MOTOR.get(joint, _DM_4310), _ARM_FREQ
    return JointDrive(armature, inertia * w**2, 2.0 * _DAMPING_RATIO * inertia * w, effort)


def yam_xml(task: str = "yam") -> Path:
    """The path of mjlab's ``yam.xml``, without importing mjlab.

    Raises:
        TaskError: mjlab is not installed, or its wheel lacks the file (names the fix).
    """
    return mjlab_asset(_YAM_XML, task, "i2rt YAM")


def assets_available() -> bool:
    """Whether :func:`yam_xml` finds the model (for tests and listings)."""
    try:
        yam_xml()
    except TaskError:
        return False
    return True


def _set_collisions(spec: mujoco.MjSpec) -> None:
    """mjlab's ``GRIPPER_ONLY_COLLISION``; every other robot geom (the visual meshes) stops colliding."""
    for geom in spec.geoms:
        name = geom.name or ""
        if not name.endswith("_collision"):
            geom.contype, geom.conaffinity = 0, 0
            continue
        gripper = name.startswith(("link6_", "lf_", "rf_"))
        tip = name.startswith(("lf_down", "rf_down")) and name[7:-10] in {str(i) for i in range(6, 12)}
        geom.contype = geom.conaffinity = 1 if gripper else 0
        geom.condim = 6 if tip else 3
        geom.priority = 1 if tip else 0
        if tip:
            geom.friction = [1.0, 5e-3, 5e-4]
            geom.solref = [0.01, 1.0]
        else:
            geom.friction = [0.6, geom.friction[1], geom.friction[2]]


def _add_actuators(spec: mujoco.MjSpec) -> None:
    """One ``<position>`` actuator per arm joint and on the gripper (mjlab's ``create_position_actuator``)."""
    for name in (*ARM_JOINTS, GRIPPER_JOINT):
        add_position_actuator(spec, name, drive_of(name))


def build_model(with_cube: bool, task: str = "yam") -> mujoco.MjModel:
    """Compile mjlab's YAM with its actuators, collisions, floor, wrist-ground sensor, solver options and,
    if ``with_cube``, the cube (its free joint after the arm's joints in ``qpos``).

    Raises:
        TaskError: The model is not installed (see :func:`yam_xml`).
    """
    spec = mujoco.MjSpec.from_file(str(yam_xml(task)))
    _set_collisions(spec)
    spec.body("arm").pos = [0.0, 0.0, BASE_HEIGHT]
    spec.worldbody.add_body(name="terrain").add_geom(
        name="terrain", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.01]
    )
    _add_actuators(spec)
    if with_cube:
        cube = spec.worldbody.add_body(name="cube")
        cube.add_freejoint(name="cube_joint")
        cube.add_geom(name="cube_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[CUBE_HALF] * 3, mass=CUBE_MASS)
    # intprm: data = force (bit 1), reduce = netforce (3), one slot: the wrist subtree against the ground.
    spec.add_sensor(
        name="ee_ground_force",
        type=mujoco.mjtSensor.mjSENS_CONTACT,
        objtype=mujoco.mjtObj.mjOBJ_XBODY,
        objname="link_6",
        reftype=mujoco.mjtObj.mjOBJ_BODY,
        refname="terrain",
        intprm=[2, 3, 1],
    )
    o = spec.option
    o.timestep = 0.005
    o.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    o.solver = mujoco.mjtSolver.mjSOL_NEWTON
    o.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    o.jacobian = mujoco.mjtJacobian.mjJAC_AUTO
    o.iterations, o.ls_iterations = 10, 20
    o.tolerance, o.ls_tolerance = 1e-8, 0.01
    o.impratio, o.ccd_iterations = 10.0, 50
    return spec.compile()


def home_qpos(model: mujoco.MjModel) -> np.ndarray:
    """The arm's ``qpos`` at mjlab's home keyframe (cube coordinates, if any, left 0), ``[nq]``."""
    q = np.zeros(model.nq)
    for name, value in HOME.items():
        q[model.jnt_qposadr[model.joint(name).id]] = value
    return q
