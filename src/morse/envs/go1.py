"""Unitree Go1 tracking velocity commands on flat ground: the paper's Unitree-A1 rows (``tab:definition``) on
the Go1 that mjlab ships, N native-MuJoCo envs stepped as a batch on the CPU.

``go1-2obj`` has the paper's two terms (xy-velocity tracking, action rate), ``go1-9obj`` its nine (xy and yaw
tracking, z velocity, xy angular velocity, joint torques, joint accelerations, action rate, feet air time,
flat orientation); :mod:`morse.envs.go1_terms` defines them. The robot, its actuators and the simulation are
mjlab 1.6.0's ``Mjlab-Velocity-Flat-Unitree-Go1`` (:mod:`morse.envs.go1_model`); so are the MDP's parts:

* action ``a [12]`` (clipped to ``[-10, 10]``): joint targets ``q_default + s * a`` with mjlab's per-motor
  scale ``s = 0.25 effort / kp``, held for 4 physics steps of 5 ms (control ``dt = 0.02`` s);
* observation ``[48]`` (mjlab's actor terms, without their noise): IMU linear and angular velocity,
  projected gravity, joint positions relative to the default pose, joint velocities, last action, command;
* command ``(v*_x, v*_y, w*_z)`` in the trunk frame, redrawn every 3-8 s: ``v*_x, v*_y ~ U(-1, 1)``,
  ``w*_z ~ U(-0.5, 0.5)``; 30 % of draws steer toward a random heading instead (``w*_z = 0.5 *`` the
  heading error, clipped), 20 % walk straight ahead (``v*_x = max(|v*_x|, 0.3)``, ``v*_y = w*_z = 0``),
  10 % stand;
* reset: the default pose at rest, 1-5 cm above the nominal 0.278 m height, random yaw (and x, y offsets);
* termination: the trunk tilts more than 70 degrees (mjlab's flat-terrain ``fell_over``); truncation after
  the paper's 250 steps (5 s; mjlab's episodes are 20 s).

Not carried over from mjlab: its domain randomisation (foot friction, trunk CoM, encoder bias, pushes),
observation noise and command curriculum (first stage kept), which the paper's protocol does not need and
which deterministic evaluation would have to switch off. MuJoCo's instability reset (a bad ``qacc``) ends
the episode as terminated and is counted in :attr:`Go1Envs.unstable_resets`. Terms and terminations read the
state at the end of the control step (mjlab's read kinematics one physics step stale); torques, joint
accelerations and foot contacts are those of the last physics step, as mjlab's.

Each env draws its resets and commands from its own generator, seeded by ``reset(seeds)`` (or from the
constructor's seed for the first episodes), so an episode is a function of its seed and the policy alone.

Success (:class:`Criteria`): the episode survives to the time limit, its mean xy tracking error
``mean_t |v*_xy - v_xy|`` (m/s) stays below ``tracking_error`` and its summed action rate
``sum_t |a_t - a_{t-1}|^2`` below ``action_rate`` (the paper's "L2 tracking error < 0.22" and "L2 action rate
< 40": a mean velocity error, as Isaac Lab's ``error_vel_xy`` metric, and a sum of the table's raw penalty,
0.16 per step over 250 steps; see :data:`morse.envs.go1_tasks.CRITERIA`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
import torch

from morse.envs.go1_model import (
    IMU_POS,
    JOINT_NAMES,
    SimOptions,
    build_model,
    default_joint_pos,
    drive_of,
    foot_contact_adr,
)
from morse.envs.go1_terms import (
    TERMS_2OBJ,
    TERMS_9OBJ,
    AirTime,
    CommandParams,
    Commands,
    TermParams,
    air_time_reward,
    heading,
    observe,
    projected_gravity,
    raw_terms,
    tracking_error,
)
from morse.envs.mj_batch import BAD_STATE, MjBatch
from morse.tasks.vec_env import EpisodeSums, VecStep

TERMS = {2: TERMS_2OBJ, 9: TERMS_9OBJ}


@dataclass(frozen=True)
class Go1Params:
    """Episode and reset constants (mjlab's Go1 flat velocity task, the paper's episode length).

    Attributes:
        episode_steps: Control steps per episode (the paper's Unitree-A1: 250).
        decimation: Physics steps per control step (mjlab: 4).
        init_height: Nominal trunk height of the default pose, m (mjlab's ``INIT_STATE``).
        reset_xy: Reset x and y offsets ``U(-r, r)``, m.
        reset_z: Reset height offset range above ``init_height``, m.
        reset_yaw: Reset yaw ``U(-r, r)``, rad.
        fell_over_deg: Terminated when the trunk z axis is further than this from vertical, degrees.
        action_clip: Actions are clipped to ``[-clip, clip]`` (mjlab clips none; this bounds the Box).
        sim: Solver settings.
        commands: Command sampling.
        terms: Term constants.
    """

    episode_steps: int = 250
    decimation: int = 4
    init_height: float = 0.278
    reset_xy: float = 0.5
    reset_z: tuple[float, float] = (0.01, 0.05)
    reset_yaw: float = 3.14
    fell_over_deg: float = 70.0
    action_clip: float = 10.0
    sim: SimOptions = field(default_factory=SimOptions)
    commands: CommandParams = field(default_factory=CommandParams)
    terms: TermParams = field(default_factory=TermParams)

    @property
    def dt(self) -> float:
        """Control step, s."""
        return self.sim.timestep * self.decimation


@dataclass(frozen=True)
class Criteria:
    """Success of one episode: it survives to the time limit, ``mean_t |v*_xy - v_xy| < tracking_error``
    (m/s) and ``sum_t |a_t - a_{t-1}|^2 < action_rate`` (the action-rate term's sum over the episode
    divided by ``dt``)."""

    tracking_error: float = float("inf")
    action_rate: float = float("inf")


class Go1Envs(MjBatch):
    """N Go1s on one :class:`mujoco.MjModel`, one :class:`mujoco.MjData` each, stepped together, resetting
    each episode as it ends (a :class:`~morse.tasks.vec_env.VecEnv`; see the module docstring). Its
    :class:`Criteria` are calibratable through :meth:`ended_criteria`
    (:class:`~morse.tasks.vec_env.CalibratableVecEnv`).

    Args:
        num_envs: N.
        seed: Seeds the first episodes' generators (env ``i``: the ``i``-th child of ``SeedSequence(seed)``).
        device: Where every output lives (the simulation runs on the CPU).
        n_obj: 2 or 9: the task's terms (:data:`TERMS`).
        params: Constants.
        criteria: The success test.
    """

    obs_dim = 48
    name = "go1"
    #: The term sets this class steps, by ``n_obj``.
    TERMS: ClassVar[dict[int, tuple[str, ...]]] = TERMS

    def __init__(
        self,
        num_envs: int,
        seed: int = 0,
        device: str | torch.device = "cpu",
        n_obj: int = 2,
        params: Go1Params | None = None,
        criteria: Criteria | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"go1: num_envs must be >= 1, got {num_envs}")
        if n_obj not in self.TERMS:
            raise ValueError(f"go1: n_obj must be one of {sorted(self.TERMS)}, got {n_obj}")
        self.num_envs, self.device = num_envs, torch.device(device)
        self.p = params or Go1Params()
        self.criteria = criteria or Criteria()
        self.term_names = self.TERMS[n_obj]
        self.max_episode_steps = self.p.episode_steps
        self.action_space = gym.spaces.Box(-self.p.action_clip, self.p.action_clip, (12,), np.float32)
        self.model = self._build_model(f"go1-{n_obj}obj")
        self.datas = [mujoco.MjData(self.model) for _ in range(num_envs)]
        self.default_pos = default_joint_pos()
        self.action_scale = np.array([drive_of(n).action_scale for n in JOINT_NAMES])
        self._imu = np.array(IMU_POS)
        self._fell_angle = math.radians(self.p.fell_over_deg)
        adr = foot_contact_adr(self.model)
        # Views into each MjData (their buffers never move): cheap per-env reads in the stepping loop.
        self._views = [
            (d.ctrl, d.sensordata[adr : adr + 4], d.qpos, d.qvel, d.qacc, d.actuator_force, d.warning.number)
            for d in self.datas
        ]
        n = num_envs
        self.qpos, self.qvel = np.zeros((n, self.model.nq)), np.zeros((n, self.model.nv))
        self.qacc, self.torque = np.zeros((n, self.model.nv)), np.zeros((n, self.model.nu))
        self._found = np.zeros((n, self.p.decimation, 4))
        self.action, self.prev_action = np.zeros((n, 12)), np.zeros((n, 12))
        self.commands = Commands(n, self.p.commands)
        self.air = AirTime.zeros(n)
        self.err_sum, self.rate_sum = np.zeros(n), np.zeros(n)
        self.episode = EpisodeSums(n, len(self.term_names), self.device)
        #: Episodes MuJoCo cut short by resetting an unstable simulation (ended as terminated).
        self.unstable_resets = 0
        #: ``mean_t |v*_xy - v_xy|`` and ``sum_t |a_t - a_{t-1}|^2`` of the episodes that ended at the last
        #: step (0 elsewhere), ``[N]`` float64: the criteria's statistics, for calibration.
        self.ended_tracking_error = torch.zeros(n, dtype=torch.float64, device=self.device)
        self.ended_action_rate = torch.zeros(n, dtype=torch.float64, device=self.device)
        self.rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(n)]
        self._restart(np.arange(n))

    def _build_model(self, task: str) -> mujoco.MjModel:
        return build_model(self.p.sim, task)

    # -- resets ---------------------------------------------------------------------------------------------

    def _restart(self, idx: np.ndarray) -> None:
        """Fresh episodes in envs ``idx``, each drawn from its env's generator."""
        p = self.p
        for i in idx.tolist():
            rng, d = self.rngs[i], self.datas[i]
            mujoco.mj_resetData(self.model, d)
            x, y = rng.uniform(-p.reset_xy, p.reset_xy, 2)
            z = p.init_height + rng.uniform(*p.reset_z)
            yaw = rng.uniform(-p.reset_yaw, p.reset_yaw)
            d.qpos[:3] = (x, y, z)
            d.qpos[3:7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
            d.qpos[7:] = self.default_pos
            mujoco.mj_forward(self.model, d)
            self.qpos[i], self.qvel[i] = d.qpos, d.qvel
            self.commands.resample(i, rng)
        self.action[idx] = 0.0
        self.prev_action[idx] = 0.0
        self.air.restart(idx)
        self.err_sum[idx] = 0.0
        self.rate_sum[idx] = 0.0
        self.episode.restart(torch.as_tensor(idx, device=self.device))
        self.commands.update(idx, heading(self.qpos[idx, 3:7]))

    # -- stepping -------------------------------------------------------------------------------------------

    def _simulate(self, target: np.ndarray) -> np.ndarray:
        """Hold joint targets ``[N, 12]`` for ``decimation`` physics steps; returns the envs MuJoCo reset."""
        m, step = self.model, mujoco.mj_step
        found = self._found
        bad = np.zeros(self.num_envs, dtype=bool)
        for i, (ctrl, contact, qpos, qvel, qacc, force, warnings) in enumerate(self._views):
            d = self.datas[i]
            ctrl[:] = target[i]
            for k in range(self.p.decimation):
                step(m, d)
                found[i, k] = contact  # computed by the step's forward pass, as mjlab's sensors
            self.qpos[i], self.qvel[i], self.qacc[i], self.torque[i] = qpos, qvel, qacc, force
            bad[i] = warnings[BAD_STATE].any()  # zeroed by every reset (mj_resetData)
            self._after_physics(i, d)
        return bad

    def _after_physics(self, i: int, d: mujoco.MjData) -> None:
        """Read what a subclass's terms need from env ``i`` after its physics steps (none here)."""

    def _update_air(self) -> None:
        """Fold the control step's physics-step foot contacts into the air timers."""
        for k in range(self.p.decimation):
            self.air.update(self._found[:, k] > 0, self.p.sim.timestep)

    def _raw_terms(self, a: np.ndarray) -> dict[str, np.ndarray]:
        """Advance the air timers by the step's foot contacts; the raw terms ``[N]`` each (before ``dt``) of
        the step that took action ``a`` ``[N, 12]``. Called once per step."""
        self._update_air()
        cmd = self.commands.vel
        air = air_time_reward(self.air, cmd, self.p.dt, self.p.terms)
        return raw_terms(
            self.qpos, self.qvel, self.qacc, self.torque, a, self.prev_action, cmd, air, self.p.terms
        )

    def _observe(self, idx: np.ndarray | slice = slice(None)) -> np.ndarray:
        return observe(
            self.qpos[idx],
            self.qvel[idx],
            self.default_pos,
            self._imu,
            self.action[idx],
            self.commands.vel[idx],
        )

    @torch.no_grad()
    def step(self, actions: torch.Tensor) -> VecStep:
        """One control step of every env (``actions`` ``[N, 12]``, clipped to the Box)."""
        if tuple(actions.shape) != (self.num_envs, 12):
            raise ValueError(f"go1: actions must be [{self.num_envs}, 12], got {list(actions.shape)}")
        p = self.p
        a = np.clip(actions.detach().to("cpu", torch.float64).numpy(), -p.action_clip, p.action_clip)
        self.prev_action, self.action = self.action, a
        unstable = self._simulate(self.default_pos + self.action_scale * a)
        raw = self._raw_terms(a)
        cmd = self.commands.vel
        terms = np.stack([raw[n] for n in self.term_names], axis=1) * p.dt
        terms[unstable] = 0.0  # the state after MuJoCo's reset belongs to no episode
        self.err_sum += tracking_error(self.qpos, self.qvel, cmd)
        self.rate_sum += np.sum((a - self.prev_action) ** 2, axis=1)
        # mjlab's bad_orientation: the angle between gravity and the trunk's -z axis.
        fell = np.arccos(np.clip(-projected_gravity(self.qpos[:, 3:7])[:, 2], -1.0, 1.0)) > self._fell_angle
        terminated = fell | unstable
        self.unstable_resets += int(unstable.sum())
        length_now = self.episode.length.cpu().numpy() + 1
        truncated = (length_now >= p.episode_steps) & ~terminated
        done = terminated | truncated
        r = self._to_torch(terms, torch.float32)
        done_t = self._to_torch(done, torch.bool)
        length, term_sums = self.episode.add(r, done_t)
        mean_err = self.err_sum / length_now
        success = (
            truncated
            & (mean_err < self.criteria.tracking_error)
            & (self.rate_sum < self.criteria.action_rate)
        )
        self.ended_tracking_error = self._to_torch(np.where(done, mean_err, 0.0), torch.float64)
        self.ended_action_rate = self._to_torch(np.where(done, self.rate_sum, 0.0), torch.float64)
        # Commands advance where the episode goes on (mjlab: the reset envs' timers start full).
        live = np.flatnonzero(~done)
        self.commands.time_left[live] -= p.dt
        for i in live[self.commands.time_left[live] <= 0.0].tolist():
            self.commands.resample(i, self.rngs[i])
        self.commands.update(live, heading(self.qpos[live, 3:7]))
        return self._finish_step(r, terminated, truncated, success, length, term_sums)

    def ended_criteria(self) -> dict[str, torch.Tensor]:
        """The :class:`Criteria` statistics of the episodes that ended at the last step, ``[N]`` float64
        each (0 elsewhere): :attr:`ended_tracking_error` and :attr:`ended_action_rate`."""
        return {"tracking_error": self.ended_tracking_error, "action_rate": self.ended_action_rate}

    # -- checkpoints ----------------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything :meth:`load_state_dict` needs to continue bit for bit: each MjData's integration state
        (``mjSTATE_INTEGRATION``: time, qpos, qvel, controls, solver warm start), actions, commands, air
        timers, criteria sums, episode sums and every env's generator."""
        return {
            "mj": self._get_mj_states(),
            "action": self.action.copy(),
            "prev_action": self.prev_action.copy(),
            "commands": self.commands.state_dict(),
            "air": self.air.state_dict(),
            "err_sum": self.err_sum.copy(),
            "rate_sum": self.rate_sum.copy(),
            "episode": self.episode.state_dict(),
            "rngs": [g.bit_generator.state for g in self.rngs],
            "unstable_resets": self.unstable_resets,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._set_mj_states(state["mj"])
        for i, d in enumerate(self.datas):
            self.qpos[i], self.qvel[i] = d.qpos, d.qvel
        self.action = np.array(state["action"], dtype=np.float64)
        self.prev_action = np.array(state["prev_action"], dtype=np.float64)
        self.commands.load_state_dict(state["commands"])
        self.air.load_state_dict(state["air"])
        self.err_sum = np.array(state["err_sum"], dtype=np.float64)
        self.rate_sum = np.array(state["rate_sum"], dtype=np.float64)
        self.episode.load_state_dict(state["episode"])
        for g, s in zip(self.rngs, state["rngs"], strict=True):
            g.bit_generator.state = s
        self.unstable_resets = int(state["unstable_resets"])
