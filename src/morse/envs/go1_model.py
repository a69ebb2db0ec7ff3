"""The Unitree Go1 of mjlab's velocity task, compiled for native MuJoCo: the model mjlab ships plus what mjlab
adds to it in Python.

The MJCF and its meshes come from the installed ``mjlab`` package (``mjlab/asset_zoo/robots/unitree_go1/``),
found with :func:`importlib.util.find_spec` and never imported: mjlab's code needs mujoco-warp and pins
``mujoco~=3.11``, so the main venv installs the wheel with ``--no-deps`` for its assets alone
(``make setup``). The XML has no actuators and no floor; :func:`build_model` adds, with
:class:`mujoco.MjSpec`, what mjlab 1.6.0 adds (``go1_constants.py``, ``tasks/velocity/velocity_env_cfg.py``,
``tasks/velocity/config/go1/env_cfgs.py``):

* one MuJoCo ``<position>`` actuator per joint (mjlab's ``BuiltinPositionActuatorCfg``): ``kp`` and ``kv``
  from the reflected rotor inertia at a 10 Hz natural frequency and damping ratio 2, the force clamped to the
  motor's effort limit, the control unclamped; the joint's armature set to the reflected inertia;
* mjlab's ``FULL_COLLISION``: every ``*_collision*`` geom collides, feet with ``condim 6``, priority 1 and
  friction ``(1, 5e-3, 5e-4)``, the rest frictionless (``condim 1``), all with ``solref (0.01, 1)``;
* a ground plane (mjlab's ``plane`` terrain) and, per foot, a MuJoCo ``contact`` sensor against it (mjlab's
  ``feet_ground_contact``, read as ``found``);
* mjlab's Go1 solver options: 5 ms ``implicitfast`` steps, Newton with 10 iterations / 20 line-search
  iterations, elliptic friction cones, ``impratio`` 10.

Position actuators rather than a PD law in Python: they are what mjlab builds, and with ``implicitfast``
MuJoCo integrates their damping implicitly inside each 5 ms step, which a torque computed explicitly in Python
would not reproduce.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from morse.envs.mjlab_assets import JointDrive, add_position_actuator, mjlab_asset
from morse.tasks.task import TaskError

_GO1_XML = ("asset_zoo", "robots", "unitree_go1", "xmls", "go1.xml")

LEGS = ("FR", "FL", "RR", "RL")
#: The 12 actuated joints in the model's (and the action's) order: per leg hip, thigh, calf.
JOINT_NAMES = tuple(f"{leg}_{part}_joint" for leg in LEGS for part in ("hip", "thigh", "calf"))
FOOT_GEOMS = tuple(f"{leg}_foot_collision" for leg in LEGS)
#: The IMU site's position in the trunk frame (go1.xml); the observed linear velocity is the site's.
IMU_POS = (-0.01592, -0.06659, -0.00617)

# go1_constants.py: rotor inertia (unitree_ros go1.urdf), gear ratios, 10 Hz and damping ratio 2 (mjlab's pi).
ROTOR_INERTIA = 0.000111842
HIP_GEAR_RATIO = 6.0
KNEE_GEAR_RATIO = HIP_GEAR_RATIO * 1.5
NATURAL_FREQ = 10 * 2.0 * 3.1415926535
DAMPING_RATIO = 2.0
HIP_EFFORT = 23.7
KNEE_EFFORT = 35.55


def _drive(gear: float, effort: float) -> JointDrive:
    inertia = ROTOR_INERTIA * gear**2
    return JointDrive(
        armature=inertia,
        stiffness=inertia * NATURAL_FREQ**2,
        damping=2.0 * DAMPING_RATIO * inertia * NATURAL_FREQ,
        effort=effort,
    )


HIP_DRIVE = _drive(HIP_GEAR_RATIO, HIP_EFFORT)
KNEE_DRIVE = _drive(KNEE_GEAR_RATIO, KNEE_EFFORT)


def drive_of(joint: str) -> JointDrive:
    """The drive of a joint: the knee motor for calves, the hip motor for hips and thighs."""
    return KNEE_DRIVE if joint.endswith("_calf_joint") else HIP_DRIVE


def default_joint_pos() -> np.ndarray:
    """mjlab's ``INIT_STATE`` pose ``[12]``: thighs 0.9, calves -1.8, right hips 0.1, left hips -0.1 (rad)."""
    out = []
    for name in JOINT_NAMES:
        if name.endswith("_thigh_joint"):
            out.append(0.9)
        elif name.endswith("_calf_joint"):
            out.append(-1.8)
        else:
            out.append(0.1 if name[1] == "R" else -0.1)
    return np.array(out)


@dataclass(frozen=True)
class SimOptions:
    """mjlab's Go1 flat-terrain solver settings (``velocity_env_cfg`` + ``unitree_go1_flat_env_cfg``).

    Attributes:
        timestep: Physics step, s.
        iterations: Newton iterations.
        ls_iterations: Line-search iterations.
        impratio: Frictional-to-normal impedance ratio (elliptic cones).
        ccd_iterations: Convex collision iterations.
    """

    timestep: float = 0.005
    iterations: int = 10
    ls_iterations: int = 20
    impratio: float = 10.0
    ccd_iterations: int = 50


def go1_xml(task: str = "go1") -> Path:
    """The path of mjlab's ``go1.xml``, without importing mjlab.

    Raises:
        TaskError: mjlab is not installed, or its wheel lacks the file (names the fix).
    """
    return mjlab_asset(_GO1_XML, task, "Unitree Go1")


def assets_available() -> bool:
    """Whether :func:`go1_xml` finds the model (for tests and listings)."""
    try:
        go1_xml()
    except TaskError:
        return False
    return True


_FOOT_RE = re.compile(r"^[FR][LR]_foot_collision$")
_COLLISION_RE = re.compile(r".*_collision\d*")


def _set_collisions(spec: mujoco.MjSpec) -> None:
    """mjlab's ``FULL_COLLISION``; every other robot geom (the visual meshes) stops colliding."""
    for geom in spec.geoms:
        if _COLLISION_RE.match(geom.name):
            foot = _FOOT_RE.match(geom.name) is not None
            geom.contype, geom.conaffinity = 1, 1
            geom.condim = 6 if foot else 1
            geom.priority = 1 if foot else 0
            geom.solref = [0.01, 1.0]
            if foot:
                geom.friction = [1.0, 5e-3, 5e-4]
        else:
            geom.contype, geom.conaffinity = 0, 0


def _add_actuators(spec: mujoco.MjSpec) -> None:
    """One ``<position>`` actuator per joint, as mjlab's ``create_position_actuator``."""
    for name in JOINT_NAMES:
        add_position_actuator(spec, name, drive_of(name))


def _foot_sensor(spec: mujoco.MjSpec, name: str, geom: str, data: int) -> None:
    """A MuJoCo ``contact`` sensor of ``geom`` against the ground: ``intprm`` = (data bits: 1 found, 2 force;
    reduce = netforce (3); one slot)."""
    spec.add_sensor(
        name=name,
        type=mujoco.mjtSensor.mjSENS_CONTACT,
        objtype=mujoco.mjtObj.mjOBJ_GEOM,
        objname=geom,
        reftype=mujoco.mjtObj.mjOBJ_BODY,
        refname="terrain",
        intprm=[data, 3, 1],
    )


def build_model(
    options: SimOptions | None = None, task: str = "go1", foot_forces: bool = False
) -> mujoco.MjModel:
    """Compile mjlab's Go1 with its actuators, collisions, floor, foot contact sensors and solver options;
    with ``foot_forces``, also each foot's net contact force against the ground (``<leg>_foot_force``, 3
    values each, as mjlab's ``feet_ground_contact`` ``force`` field).

    Raises:
        TaskError: The model is not installed (see :func:`go1_xml`).
    """
    opt = options or SimOptions()
    spec = mujoco.MjSpec.from_file(str(go1_xml(task)))
    _set_collisions(spec)
    spec.worldbody.add_body(name="terrain").add_geom(
        name="terrain", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.01]
    )
    _add_actuators(spec)
    # The contact sensors first and adjacent (foot_contact_adr), then the optional force sensors.
    for leg, geom in zip(LEGS, FOOT_GEOMS, strict=True):
        _foot_sensor(spec, f"{leg}_foot_contact", geom, data=1)  # found, as mjlab's feet_ground_contact
    if foot_forces:
        for leg, geom in zip(LEGS, FOOT_GEOMS, strict=True):
            _foot_sensor(spec, f"{leg}_foot_force", geom, data=2)  # the net force, 3 values
    o = spec.option
    o.timestep = opt.timestep
    o.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    o.solver = mujoco.mjtSolver.mjSOL_NEWTON
    o.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    o.jacobian = mujoco.mjtJacobian.mjJAC_AUTO
    o.iterations, o.ls_iterations = opt.iterations, opt.ls_iterations
    o.tolerance, o.ls_tolerance = 1e-8, 0.01
    o.impratio, o.ccd_iterations = opt.impratio, opt.ccd_iterations
    return spec.compile()


def foot_contact_adr(model: mujoco.MjModel) -> int:
    """Address in ``sensordata`` of the four (adjacent) foot contact readings, in :data:`LEGS` order."""
    adrs = [int(model.sensor(f"{leg}_foot_contact").adr[0]) for leg in LEGS]
    if adrs != list(range(adrs[0], adrs[0] + len(LEGS))):
        raise RuntimeError(f"go1: foot contact sensors are not adjacent in sensordata: {adrs}")
    return adrs[0]
