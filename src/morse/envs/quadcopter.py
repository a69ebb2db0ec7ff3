"""A Crazyflie-like quadcopter flying to a goal, N envs integrated at once in torch (CPU or GPU).

The dynamics and the reward terms are those of Isaac Lab's ``Isaac-Quadcopter-Direct`` task (the paper's
*Quadcopter*, ``tab:definition``): one free rigid body; the action ``a in [-1, 1]^4`` sets the total thrust
along the body z axis, ``thrust_to_weight * m g * (a_0 + 1) / 2``, and the body moments
``moment_scale * a_{1:4}``; physics at 100 Hz, two physics steps per control step (``dt = 0.02`` s). An
episode ends when the body leaves ``0.1 < z < 2`` (terminated) or after ``episode_steps`` control steps
(truncated). Resets put the body at rest at ``(0, 0, 0.5)``, level, with a goal drawn uniformly from
``[-2, 2]^2 x [0.5, 1.5]``.

Observation ``[N, 12]``: linear and angular velocity in the body frame, gravity direction in the body frame,
goal position in the body frame (Isaac Lab's order). The per-step heuristic terms ``[N, 3]`` are Isaac Lab's
reward terms before their scales, times the control ``dt`` (as its reward manager applies them):
``distance_to_goal = (1 - tanh(|p - p*| / 0.8)) dt``, ``lin_vel = -|v_b|^2 dt``, ``ang_vel = -|w_b|^2 dt``.

Integration is semi-implicit Euler: velocities from forces first, then positions and the orientation
from the new velocities (the quaternion turned exactly by ``|w| dt`` about ``w``); Euler's equations give
the angular acceleration with the gyroscopic term. Mass and inertia are the Crazyflie 2.0's identified values
(Foerster 2015, "System identification of the Crazyflie 2.0 nano quadrocopter"); Isaac Lab's asset is the
same airframe. No aerodynamic drag, no rotor dynamics: what Isaac Lab's direct task models too, since it
applies the thrust and moments as external wrenches on the body.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from morse.envs.isaac_settings import isaac_defaults
from morse.tasks.task import Task, TaskError
from morse.tasks.vec_env import EpisodeSums, VecEnv, VecStep

TERM_NAMES = ("distance_to_goal", "lin_vel", "ang_vel")
#: Isaac Lab's reward scales of the three terms (the Oracle's weights before any rescaling to the bounds).
ISAAC_SCALES = {"distance_to_goal": 15.0, "lin_vel": 0.05, "ang_vel": 0.01}


@dataclass(frozen=True)
class QuadcopterParams:
    """Physical and episode constants.

    Attributes:
        mass: Body mass, kg.
        inertia: Principal moments of inertia ``(Ixx, Iyy, Izz)``, kg m^2.
        gravity: m/s^2.
        thrust_to_weight: Maximum thrust over weight (Isaac Lab: 1.9).
        moment_scale: Body moment per unit action, N m (Isaac Lab: 0.01).
        physics_dt: Physics step, s (Isaac Lab: 1/100).
        decimation: Physics steps per control step (Isaac Lab: 2).
        episode_steps: Control steps per episode (the paper's Quadcopter: 200).
        z_min: Terminated below this height, m.
        z_max: Terminated above this height, m.
        start: Reset position, m.
        goal_xy: Goal x and y drawn from ``[-goal_xy, goal_xy]``, m.
        goal_z: Goal height range, m.
        distance_scale: The ``0.8`` of ``1 - tanh(d / 0.8)``, m.
        max_angular_speed: Body rates are clamped to this norm, rad/s, as physics engines clamp a rigid
            body's angular speed: without it a saturated moment spins the body up without bound (716 rad/s^2
            about x) and the explicit gyroscopic term diverges.
    """

    mass: float = 0.027
    inertia: tuple[float, float, float] = (1.395e-5, 1.436e-5, 2.173e-5)
    gravity: float = 9.81
    thrust_to_weight: float = 1.9
    moment_scale: float = 0.01
    physics_dt: float = 0.01
    decimation: int = 2
    episode_steps: int = 200
    z_min: float = 0.1
    z_max: float = 2.0
    start: tuple[float, float, float] = (0.0, 0.0, 0.5)
    goal_xy: float = 2.0
    goal_z: tuple[float, float] = (0.5, 1.5)
    distance_scale: float = 0.8
    max_angular_speed: float = 100.0

    @property
    def dt(self) -> float:
        """Control step, s."""
        return self.physics_dt * self.decimation


@dataclass
class BodyState:
    """Rigid-body state of N quadcopters.

    Attributes:
        pos: World position, ``[N, 3]``.
        quat: Orientation, world-from-body unit quaternion ``(w, x, y, z)``, ``[N, 4]``.
        vel: World linear velocity, ``[N, 3]``.
        omega: Body angular velocity, ``[N, 3]``.
    """

    pos: torch.Tensor
    quat: torch.Tensor
    vel: torch.Tensor
    omega: torch.Tensor


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``R(q) v`` for unit quaternions ``q`` ``[N, 4]`` (w, x, y, z) and vectors ``v`` ``[N, 3]``."""
    w, u = q[:, :1], q[:, 1:]
    t = 2.0 * torch.linalg.cross(u, v)
    return v + w * t + torch.linalg.cross(u, t)


def quat_rotate_inverse(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``R(q)^T v``: world vectors ``[N, 3]`` in the body frame."""
    conj = torch.cat([q[:, :1], -q[:, 1:]], dim=1)
    return quat_rotate(conj, v)


def _quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    aw, ax, ay, az = a.unbind(1)
    bw, bx, by, bz = b.unbind(1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=1,
    )


def physics_step(s: BodyState, thrust: torch.Tensor, moment: torch.Tensor, p: QuadcopterParams) -> BodyState:
    """One semi-implicit Euler step of ``p.physics_dt``.

    Args:
        s: The state.
        thrust: Thrust along the body z axis, N, ``[N]``.
        moment: Body moments, N m, ``[N, 3]``.
        p: Constants.
    """
    dt = p.physics_dt
    inertia = torch.tensor(p.inertia, dtype=s.omega.dtype, device=s.omega.device)
    body_z_force = torch.zeros_like(s.vel)
    body_z_force[:, 2] = thrust
    acc = quat_rotate(s.quat, body_z_force) / p.mass
    acc[:, 2] -= p.gravity
    vel = s.vel + dt * acc
    # Euler's equations in the body frame: I dw/dt = tau - w x (I w).
    omega = s.omega + dt * (moment - torch.linalg.cross(s.omega, s.omega * inertia)) / inertia
    omega = omega * (p.max_angular_speed / omega.norm(dim=1, keepdim=True).clamp_min(p.max_angular_speed))
    pos = s.pos + dt * vel
    # The body turns by |w| dt about w over the step: q <- q (x) exp(w dt / 2), exact for constant w.
    rate = omega.norm(dim=1, keepdim=True)
    half = 0.5 * dt * rate
    axis_scale = 0.5 * dt * torch.sinc(half / torch.pi)  # sin(half) / rate, also where rate = 0
    dq = torch.cat([torch.cos(half), axis_scale * omega], dim=1)
    quat = _quat_mul(s.quat, dq)
    quat = quat / quat.norm(dim=1, keepdim=True)
    return BodyState(pos, quat, vel, omega)


def wrench(actions: torch.Tensor, p: QuadcopterParams) -> tuple[torch.Tensor, torch.Tensor]:
    """``(thrust [N], moment [N, 3])`` of actions ``[N, 4]`` (clipped to ``[-1, 1]``)."""
    a = actions.clamp(-1.0, 1.0)
    thrust = p.thrust_to_weight * p.mass * p.gravity * (a[:, 0] + 1.0) / 2.0
    return thrust, p.moment_scale * a[:, 1:]


def observe(s: BodyState, goal: torch.Tensor) -> torch.Tensor:
    """Observation ``[N, 12]``: body-frame linear velocity, angular velocity, gravity direction, goal."""
    down = torch.zeros_like(s.pos)
    down[:, 2] = -1.0
    return torch.cat(
        [
            quat_rotate_inverse(s.quat, s.vel),
            s.omega,
            quat_rotate_inverse(s.quat, down),
            quat_rotate_inverse(s.quat, goal - s.pos),
        ],
        dim=1,
    )


def terms(s: BodyState, goal: torch.Tensor, p: QuadcopterParams) -> torch.Tensor:
    """Heuristic terms ``[N, 3]`` in :data:`TERM_NAMES` order (see the module docstring)."""
    dist = (goal - s.pos).norm(dim=1)
    v_b = quat_rotate_inverse(s.quat, s.vel)
    return torch.stack(
        [
            (1.0 - torch.tanh(dist / p.distance_scale)) * p.dt,
            -(v_b**2).sum(1) * p.dt,
            -(s.omega**2).sum(1) * p.dt,
        ],
        dim=1,
    )


@dataclass(frozen=True)
class Criteria:
    """Success of one episode: it survives to the time limit and its integrals ``sum |p - p*| dt`` (m s),
    ``sum |v_b|^2 dt`` and ``sum |w_b|^2 dt`` stay below the limits: the paper's three criteria (distance
    to the goal, linear velocity, angular velocity), each accumulated over the episode. Integrating the
    distance (rather than judging the last step) rewards reaching the goal early and staying there, and
    does not hinge on a steady-state offset of a few centimetres."""

    distance: float = float("inf")
    lin_vel: float = float("inf")
    ang_vel: float = float("inf")


class QuadcopterEnvs(VecEnv):
    """N quadcopters stepped together on one device, resetting each episode as it ends (a
    :class:`~morse.tasks.vec_env.VecEnv`; its :class:`Criteria` calibratable through :meth:`ended_criteria`,
    :class:`~morse.tasks.vec_env.CalibratableVecEnv`).

    Args:
        num_envs: N.
        seed: Seeds the goals of the automatic resets (a torch generator on ``device``).
        device: Where the state and every output live.
        params: Constants.
        criteria: The success test.
    """

    obs_dim = 12
    term_names = TERM_NAMES

    def __init__(
        self,
        num_envs: int,
        seed: int = 0,
        device: str | torch.device = "cpu",
        params: QuadcopterParams | None = None,
        criteria: Criteria | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"quadcopter: num_envs must be >= 1, got {num_envs}")
        self.num_envs, self.device = num_envs, torch.device(device)
        self.p = params or QuadcopterParams()
        self.criteria = criteria or Criteria()
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.max_episode_steps = self.p.episode_steps
        self.gen = torch.Generator(device=self.device).manual_seed(int(seed))
        z = torch.zeros(num_envs, 3, device=self.device)
        self.state = BodyState(z.clone(), torch.zeros(num_envs, 4, device=self.device), z.clone(), z.clone())
        self.goal = z.clone()
        self.episode = EpisodeSums(num_envs, len(TERM_NAMES), self.device)
        self.dist_int = torch.zeros(num_envs, dtype=torch.float64, device=self.device)
        #: ``sum |p - p*| dt`` of the episodes that ended at the last step (0 elsewhere), ``[N]``.
        self.ended_distance = torch.zeros(num_envs, dtype=torch.float64, device=self.device)
        #: The last step's ``done`` ``[N]`` and term sums ``[N, 3]``, for :meth:`ended_criteria`.
        self._ended = (torch.zeros(num_envs, dtype=torch.bool, device=self.device), self.episode.sums.clone())
        self._restart(torch.ones(num_envs, dtype=torch.bool, device=self.device), self._draw(num_envs))

    def _draw(self, n: int, gen: torch.Generator | None = None) -> torch.Tensor:
        """``n`` goals ``[n, 3]`` uniform in the goal box."""
        p = self.p
        u = torch.rand(n, 3, generator=gen or self.gen, device=self.device)
        lo = torch.tensor([-p.goal_xy, -p.goal_xy, p.goal_z[0]], device=self.device)
        hi = torch.tensor([p.goal_xy, p.goal_xy, p.goal_z[1]], device=self.device)
        return lo + u * (hi - lo)

    def _restart(self, mask: torch.Tensor, goals: torch.Tensor) -> None:
        """Envs where ``mask`` ``[N]`` is True: at rest at the start, level, with ``goals`` ``[n, 3]``."""
        s = self.state
        s.pos[mask] = torch.tensor(self.p.start, device=self.device)
        s.quat[mask] = torch.tensor([1.0, 0.0, 0.0, 0.0], device=self.device)
        s.vel[mask] = 0.0
        s.omega[mask] = 0.0
        self.goal[mask] = goals
        self.dist_int[mask] = 0.0
        self.episode.restart(torch.nonzero(mask)[:, 0])

    def reset(self, seeds: Sequence[int], env_ids: Sequence[int] | None = None) -> torch.Tensor:
        """Fresh episodes in ``env_ids`` (default all), the ``j``-th one's goal drawn from ``seeds[j]``."""
        ids = list(range(self.num_envs)) if env_ids is None else [int(i) for i in env_ids]
        if len(seeds) != len(ids):
            raise ValueError(f"quadcopter: {len(seeds)} seeds for {len(ids)} envs")
        goals = [self._draw(1, torch.Generator(device=self.device).manual_seed(int(sd))) for sd in seeds]
        mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        mask[ids] = True
        order = torch.argsort(torch.tensor(ids))  # mask assignment fills envs in index order
        self._restart(mask, torch.cat(goals)[order.to(self.device)])
        return observe(self.state, self.goal)

    @torch.no_grad()
    def step(self, actions: torch.Tensor) -> VecStep:
        """One control step of every env (``actions`` ``[N, 4]``, clipped to ``[-1, 1]``)."""
        if tuple(actions.shape) != (self.num_envs, 4):
            raise ValueError(f"quadcopter: actions must be [{self.num_envs}, 4], got {list(actions.shape)}")
        thrust, moment = wrench(actions.to(self.device, torch.float32), self.p)
        for _ in range(self.p.decimation):
            self.state = physics_step(self.state, thrust, moment, self.p)
        if not torch.isfinite(self.state.pos).all():
            bad = torch.nonzero(~torch.isfinite(self.state.pos).all(1))[:8, 0].tolist()
            raise FloatingPointError(f"quadcopter: non-finite state in envs {bad}")
        r = terms(self.state, self.goal, self.p)
        z = self.state.pos[:, 2]
        terminated = (z < self.p.z_min) | (z > self.p.z_max)
        truncated = (self.episode.length + 1 >= self.p.episode_steps) & ~terminated
        done = terminated | truncated
        length, term_sums = self.episode.add(r, done)
        self._ended = (done, term_sums)
        self.dist_int += (self.goal - self.state.pos).norm(dim=1).double() * self.p.dt
        self.ended_distance = torch.where(done, self.dist_int, torch.zeros_like(self.dist_int))
        final_obs = observe(self.state, self.goal)
        success = truncated & self._meets_criteria(term_sums)
        self._restart(done, self._draw(int(done.sum())))
        obs = torch.where(done.unsqueeze(1), observe(self.state, self.goal), final_obs)
        return VecStep(obs, final_obs, r, terminated, truncated, success, length, term_sums)

    def ended_criteria(self) -> dict[str, torch.Tensor]:
        """The :class:`Criteria` statistics of the episodes that ended at the last step, ``[N]`` float64
        each (0 elsewhere): ``distance`` is :attr:`ended_distance`, ``lin_vel`` and ``ang_vel`` the negated
        episode sums of those two terms (``sum |v_b|^2 dt``, ``sum |w_b|^2 dt``)."""
        done, sums = self._ended
        ended = torch.where(done.unsqueeze(1), -sums[:, 1:], torch.zeros_like(sums[:, 1:]))
        return {"distance": self.ended_distance, "lin_vel": ended[:, 0], "ang_vel": ended[:, 1]}

    def _meets_criteria(self, term_sums: torch.Tensor) -> torch.Tensor:
        c = self.criteria
        # term_sums hold -sum |v|^2 dt and -sum |w|^2 dt (terms 1, 2).
        return (self.dist_int < c.distance) & (-term_sums[:, 1] < c.lin_vel) & (-term_sums[:, 2] < c.ang_vel)

    def state_dict(self) -> dict[str, Any]:
        """Everything :meth:`load_state_dict` needs to continue bit for bit (tensors on ``device``)."""
        s = self.state
        return {
            "pos": s.pos.clone(), "quat": s.quat.clone(), "vel": s.vel.clone(), "omega": s.omega.clone(),
            "goal": self.goal.clone(), "episode": self.episode.state_dict(), "gen": self.gen.get_state(),
            "dist_int": self.dist_int.clone(),
        }  # fmt: skip

    def load_state_dict(self, state: dict[str, Any]) -> None:
        dev = self.device
        self.state = BodyState(*(state[k].to(dev).clone() for k in ("pos", "quat", "vel", "omega")))
        self.goal = state["goal"].to(dev).clone()
        self.episode.load_state_dict(state["episode"])
        self.gen.set_state(state["gen"])
        self.dist_int = state["dist_int"].to(dev).clone()


#: The criteria calibrated by ``morse experiment isaac --calibrate`` (results/calibration_isaac/, rule in
#: :mod:`morse.benchmarks.vec_calibration`): from the deterministic episodes of the Oracle's final policies
#: (2.4M env steps) on the held-out seeds 100-102, seed by seed.
CRITERIA = Criteria(distance=1.8, lin_vel=12.0, ang_vel=290.0)
#: Env steps per run, by :func:`morse.benchmarks.calibration.budget` from the same calibration.
BUDGET = 3_000_000
#: The explorer's minimum try (the task default ``min_try_epochs``), from the same calibration
#: (``try_epochs``: the Oracle's epochs to 80 % success on its median seed).
MIN_TRY_EPOCHS = 600

#: Weight boxes of the two levels (as the MuJoCo tasks': the paper's Easy and Hard).
LEVELS = {"easy": (0.0, 1.0), "hard": (-1.0, 1.0)}
#: The Oracle: Isaac Lab's scales divided by the largest (15) so that they fit both boxes, ratios kept.
ORACLE = {name: scale / max(ISAAC_SCALES.values()) for name, scale in ISAAC_SCALES.items()}


def quadcopter_task(level: str = "easy", criteria: Criteria | None = None, num_envs: int = 50) -> Task:
    """The paper's Quadcopter: fly to the goal and stay there, with the three Isaac Lab terms.

    Training defaults follow the paper's Isaac settings (App. A, ``tab:hyperparameter``): 50 parallel envs,
    lr 5e-4 adapted to a KL of 0.01, value coefficient 1.0, entropy 0.01, 5 PPO epochs per batch, a weight
    step every 20 epochs and an exploration check every 100; a try at ``P = 0`` is judged once it has lasted
    :data:`MIN_TRY_EPOCHS`.

    Args:
        level: ``"easy"`` (weights in ``[0, 1]``) or ``"hard"`` (``[-1, 1]``).
        criteria: The success test (default :data:`CRITERIA`, calibrated).
        num_envs: The default ``n_envs`` of a run.

    Raises:
        TaskError: For an unknown level.
    """
    if level not in LEVELS:
        raise TaskError(f"task 'quadcopter': unknown level {level!r}; valid levels: {', '.join(LEVELS)}")
    crit = criteria or CRITERIA
    p = QuadcopterParams()

    def make_vec_env(n: int, seed: int, device: str) -> QuadcopterEnvs:
        return QuadcopterEnvs(n, seed, device, criteria=crit)

    return Task(
        name=f"quadcopter-{level}",
        make_vec_env=make_vec_env,
        terms=TERM_NAMES,
        bounds=LEVELS[level],
        oracle=ORACLE,
        description=(
            f"Isaac Lab's Quadcopter in torch, {p.episode_steps} steps: survive, sum |p - p*| dt < "
            f"{crit.distance}, sum |v|^2 dt < {crit.lin_vel}, sum |w|^2 dt < {crit.ang_vel}"
        ),
        defaults=isaac_defaults(
            num_envs=num_envs,
            episode_steps=p.episode_steps,
            total_steps=BUDGET,
            n_epochs=5,
            lr=5e-4,
            grad_every=20,
            explore_every=100,
            min_try_epochs=MIN_TRY_EPOCHS,
        ),
    )
