"""The paper's Reach-Franka and Lift-Franka rows (``tab:definition``) on the i2rt YAM arm that mjlab ships, N
native-MuJoCo envs stepped as a batch on the CPU.

No Franka model ships in a package these machines can install (Isaac Lab fetches its assets at run time),
so the arm is mjlab 1.6.0's YAM (:mod:`morse.envs.yam_model`), with mjlab's actuators and its lift task's
simulation; the terms are the table's (:mod:`morse.envs.yam_terms`). Both tasks:

* action (clipped to ``[-10, 10]``): joint targets ``q_home + s * a`` with mjlab's per-motor scale
  ``s = 0.25 effort / kp``, held for 4 physics steps of 5 ms (control ``dt = 0.02`` s); ``reach`` moves the
  six arm joints, ``lift`` also the gripper (7 actions);
* 250-step episodes (the paper's), one goal per episode; terminated when the wrist's subtree presses on the
  ground with more than 10 N (mjlab's lift ``ee_ground_collision``; applied to reach too);
* reset: the arm at mjlab's home pose, at rest;
* terms and terminations read the grasp site's pose and the ground force of the last physics step's
  forward pass (5 ms stale; mjlab's sensors and kinematics are read the same way), joint positions and
  velocities after it.

``reach``: the goal is a grasp-site pose (position and orientation) that the arm reaches at joint positions
drawn around home (:class:`~morse.envs.yam_terms.GoalParams`); success (:class:`ReachCriteria`): the episode
survives, and over the episode the mean position error, ``1 -`` the mean fine-grained reward, the mean
orientation error stay below their limits and the summed action rate ``sum_t |a_t - a_{t-1}|^2`` below its
limit (the table's "position tracking error < 0.2, fine-grained tracking reward > 0.5, orientation error
< 0.6, L2 action rate < 100").

``lift``: mjlab's 4 cm cube starts on the ground in front of the arm; its goal is a point 0.2-0.4 m up;
success (:class:`LiftCriteria`): the episode survives, the mean distance of the cube to its goal and the
summed action rate stay below their limits (the table's "L2 object position tracking error < 0.22, L2 action
rate < 25000").

Not carried over from mjlab: its fingertip-friction randomisation, observation noise and joint-velocity
curriculum (the paper's protocol does not need them, and deterministic evaluation would have to switch them
off). Each env draws its goals from its own generator, seeded by ``reset(seeds)`` (or from the constructor's
seed for the first episodes), so an episode is a function of its seed and the policy alone.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import torch

from morse.envs.mj_batch import BAD_STATE, MjBatch
from morse.envs.mjlab_assets import soft_limits
from morse.envs.yam_model import ARM_JOINTS, GRASP_SITE, GRIPPER_JOINT, build_model, drive_of, home_qpos
from morse.envs.yam_terms import (
    LIFT_TERMS,
    REACH_TERMS,
    GoalParams,
    TermParams,
    lift_observation,
    lift_terms,
    reach_observation,
    reach_terms,
    yaw_quat,
)
from morse.tasks.vec_env import EpisodeSums, VecStep

TASKS = ("reach", "lift")


@dataclass(frozen=True)
class YamParams:
    """Episode constants.

    Attributes:
        episode_steps: Control steps per episode (the paper's Reach / Lift: 250).
        decimation: Physics steps per control step (mjlab: 4).
        action_clip: Actions are clipped to ``[-clip, clip]``.
        ground_force: Terminated when the wrist presses on the ground harder than this, N (mjlab: 10).
        goals: Goal sampling.
        terms: Term constants.
    """

    episode_steps: int = 250
    decimation: int = 4
    action_clip: float = 10.0
    ground_force: float = 10.0
    goals: GoalParams = field(default_factory=GoalParams)
    terms: TermParams = field(default_factory=TermParams)

    @property
    def dt(self) -> float:
        """Control step, s (mjlab's 5 ms physics step times the decimation)."""
        return 0.005 * self.decimation


@dataclass(frozen=True)
class ReachCriteria:
    """Reach's success limits (see the module docstring): episode means of ``|p - p*|`` (m), of ``1 -``
    the fine-grained reward and of the orientation error (rad); the summed ``|a_t - a_{t-1}|^2``."""

    position_error: float = float("inf")
    fine_shortfall: float = float("inf")
    orientation_error: float = float("inf")
    action_rate: float = float("inf")


@dataclass(frozen=True)
class LiftCriteria:
    """Lift's success limits: the episode mean of ``|p* - p_obj|`` (m); the summed ``|a_t - a_{t-1}|^2``."""

    object_error: float = float("inf")
    action_rate: float = float("inf")


class YamEnvs(MjBatch):
    """N YAM arms on one :class:`mujoco.MjModel`, one :class:`mujoco.MjData` each, stepped together,
    resetting each episode as it ends (see the module docstring); calibratable
    (:class:`~morse.tasks.vec_env.CalibratableVecEnv`).

    Args:
        num_envs: N.
        seed: Seeds the first episodes' generators (env ``i``: the ``i``-th child of ``SeedSequence(seed)``).
        device: Where every output lives (the simulation runs on the CPU).
        task: ``"reach"`` or ``"lift"``.
        params: Constants.
        criteria: The success test (:class:`ReachCriteria` or :class:`LiftCriteria`).
    """

    def __init__(
        self,
        num_envs: int,
        seed: int = 0,
        device: str | torch.device = "cpu",
        task: str = "reach",
        params: YamParams | None = None,
        criteria: ReachCriteria | LiftCriteria | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"yam: num_envs must be >= 1, got {num_envs}")
        if task not in TASKS:
            raise ValueError(f"yam: task must be one of {TASKS}, got {task!r}")
        self.task, self.num_envs, self.device = task, num_envs, torch.device(device)
        self.name = f"yam {task}"
        self.p = params or YamParams()
        self.lift = task == "lift"
        kind = LiftCriteria if self.lift else ReachCriteria
        if criteria is not None and not isinstance(criteria, kind):
            raise ValueError(f"yam {task}: criteria must be a {kind.__name__}, got {type(criteria).__name__}")
        self.criteria = criteria or kind()
        self.term_names = LIFT_TERMS if self.lift else REACH_TERMS
        self.max_episode_steps = self.p.episode_steps
        self.model = build_model(self.lift, task)
        m = self.model
        joints = (*ARM_JOINTS, GRIPPER_JOINT) if self.lift else ARM_JOINTS
        self.n_act = len(joints)
        self.obs_dim = 29 if self.lift else 25
        self.action_space = gym.spaces.Box(-self.p.action_clip, self.p.action_clip, (self.n_act,), np.float32)
        self.home = home_qpos(m)
        self.n_robot = 8  # six arm joints and two fingers lead qpos and qvel; the cube's free joint follows
        self._home_ctrl = np.array(
            [self.home[m.jnt_qposadr[m.joint(n).id]] for n in (*ARM_JOINTS, GRIPPER_JOINT)]
        )
        self.action_scale = np.array([drive_of(n).action_scale for n in joints])
        self._arm_limits = soft_limits(m.jnt_range[:6])
        self.datas = [mujoco.MjData(m) for _ in range(num_envs)]
        self._scratch = mujoco.MjData(m)
        self._site = m.site(GRASP_SITE).id
        self._force_adr = int(m.sensor("ee_ground_force").adr[0])
        n = num_envs
        self.qpos, self.qvel = np.zeros((n, m.nq)), np.zeros((n, m.nv))
        self.ee_pos, self.ee_quat = np.zeros((n, 3)), np.zeros((n, 4))
        self.ground_force = np.zeros(n)
        self.goal_pos, self.goal_quat = np.zeros((n, 3)), np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        self.action, self.prev_action = np.zeros((n, self.n_act)), np.zeros((n, self.n_act))
        self._fields = tuple(f.name for f in dataclasses.fields(kind))
        self.sums = np.zeros((n, len(self._fields)))
        self.episode = EpisodeSums(n, len(self.term_names), self.device)
        #: Episodes MuJoCo cut short by resetting an unstable simulation (ended as terminated).
        self.unstable_resets = 0
        #: The criteria's statistics of the episodes that ended at the last step (0 elsewhere), ``[N, F]``.
        self._ended = np.zeros((n, len(self._fields)))
        self.rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(n)]
        self._restart(np.arange(n))

    # -- goals and resets -----------------------------------------------------------------------------------

    def _site_pose(self, d: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, d.site_xmat[self._site])
        return d.site_xpos[self._site].copy(), quat

    def _reach_goal(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """A reachable grasp-site pose: forward kinematics at joint positions drawn around home."""
        g, d = self.p.goals, self._scratch
        r = np.asarray(g.reach_joint_range)
        for _ in range(100):
            q = np.clip(self.home[:6] + rng.uniform(-r, r), self._arm_limits[:, 0], self._arm_limits[:, 1])
            d.qpos[:] = self.home
            d.qpos[:6] = q
            mujoco.mj_kinematics(self.model, d)
            pos, quat = self._site_pose(d)
            if pos[2] >= g.reach_min_height:
                return pos, quat
        raise RuntimeError("yam reach: 100 goal draws in a row lay below reach_min_height")

    def _restart(self, idx: np.ndarray) -> None:
        """Fresh episodes in envs ``idx``, each drawn from its env's generator."""
        g = self.p.goals
        for i in idx.tolist():
            rng, d = self.rngs[i], self.datas[i]
            mujoco.mj_resetData(self.model, d)
            d.qpos[:] = self.home
            if self.lift:
                d.qpos[8:11] = (rng.uniform(*g.cube_x), rng.uniform(*g.cube_y), rng.uniform(*g.cube_z))
                d.qpos[11:15] = yaw_quat(rng.uniform(-np.pi, np.pi))
                self.goal_pos[i] = (rng.uniform(*g.goal_x), rng.uniform(*g.goal_y), rng.uniform(*g.goal_z))
            else:
                self.goal_pos[i], self.goal_quat[i] = self._reach_goal(rng)
            d.ctrl[:] = self._home_ctrl
            mujoco.mj_forward(self.model, d)
            self._read(i, d)
        self.action[idx] = 0.0
        self.prev_action[idx] = 0.0
        self.sums[idx] = 0.0
        self.episode.restart(torch.as_tensor(idx, device=self.device))

    def _read(self, i: int, d: mujoco.MjData) -> None:
        self.qpos[i], self.qvel[i] = d.qpos, d.qvel
        self.ee_pos[i], self.ee_quat[i] = self._site_pose(d)
        self.ground_force[i] = np.linalg.norm(d.sensordata[self._force_adr : self._force_adr + 3])

    # -- stepping -------------------------------------------------------------------------------------------

    def _simulate(self, target: np.ndarray) -> np.ndarray:
        """Hold joint targets ``[N, A]`` for ``decimation`` physics steps; returns the envs MuJoCo reset."""
        m = self.model
        bad = np.zeros(self.num_envs, dtype=bool)
        for i, d in enumerate(self.datas):
            d.ctrl[: self.n_act] = target[i]
            for _ in range(self.p.decimation):
                mujoco.mj_step(m, d)
            self._read(i, d)
            bad[i] = d.warning.number[BAD_STATE].any()  # zeroed by every reset (mj_resetData)
        return bad

    def _observe(self, idx: np.ndarray | slice = slice(None)) -> np.ndarray:
        nr = self.n_robot if self.lift else 6
        q_rel = self.qpos[idx, :nr] - self.home[:nr]
        qd = self.qvel[idx, :nr]
        if self.lift:
            obj = self.qpos[idx, 8:11]
            return lift_observation(q_rel, qd, self.ee_pos[idx], obj, self.goal_pos[idx], self.action[idx])
        return reach_observation(q_rel, qd, self.goal_pos[idx], self.goal_quat[idx], self.action[idx])

    def _raw_terms(self, a: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """The raw terms ``[N]`` each (before ``dt``) and the step's criteria statistics ``[N, F]`` (which
        the step adds to the episode's sums)."""
        tp = self.p.terms
        if self.lift:
            obj = self.qpos[:, 8:11]
            raw = lift_terms(self.ee_pos, obj, self.goal_pos, a, self.prev_action, tp)
            stats = [np.linalg.norm(self.goal_pos - obj, axis=1), -raw["action_rate"]]
        else:
            raw = reach_terms(
                self.ee_pos, self.ee_quat, self.goal_pos, self.goal_quat, a, self.prev_action, tp
            )
            stats = [-raw["position_error"], 1.0 - raw["position_fine"], -raw["orientation_error"]]
            stats.append(-raw["action_rate"])
        return raw, np.stack(stats, axis=1)

    @torch.no_grad()
    def step(self, actions: torch.Tensor) -> VecStep:
        """One control step of every env (``actions`` ``[N, A]``, clipped to the Box)."""
        if tuple(actions.shape) != (self.num_envs, self.n_act):
            raise ValueError(
                f"yam {self.task}: actions must be [{self.num_envs}, {self.n_act}], got {list(actions.shape)}"
            )
        p = self.p
        a = np.clip(actions.detach().to("cpu", torch.float64).numpy(), -p.action_clip, p.action_clip)
        self.prev_action, self.action = self.action, a
        unstable = self._simulate(self._home_ctrl[: self.n_act] + self.action_scale * a)
        raw, stats = self._raw_terms(a)
        terms = np.stack([raw[n] for n in self.term_names], axis=1) * p.dt
        terms[unstable] = 0.0  # the state after MuJoCo's reset belongs to no episode
        self.sums += stats
        terminated = (self.ground_force > p.ground_force) | unstable
        self.unstable_resets += int(unstable.sum())
        length_now = self.episode.length.cpu().numpy() + 1
        truncated = (length_now >= p.episode_steps) & ~terminated
        done = terminated | truncated
        r = self._to_torch(terms, torch.float32)
        length, term_sums = self.episode.add(r, self._to_torch(done, torch.bool))
        # Means over the episode, except the action rate: a sum (the last field of both criteria).
        ended = self.sums / length_now[:, None]
        ended[:, -1] = self.sums[:, -1]
        limits = np.array([getattr(self.criteria, f) for f in self._fields])
        success = truncated & np.all(ended < limits, axis=1)
        self._ended = np.where(done[:, None], ended, 0.0)
        return self._finish_step(r, terminated, truncated, success, length, term_sums)

    def ended_criteria(self) -> dict[str, torch.Tensor]:
        """The criteria's statistics of the episodes that ended at the last step, ``[N]`` float64 each (0
        elsewhere), in the criteria dataclass's field order."""
        return {f: self._to_torch(self._ended[:, j], torch.float64) for j, f in enumerate(self._fields)}

    # -- checkpoints ----------------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything :meth:`load_state_dict` needs to continue bit for bit: each MjData's integration state,
        actions, goals, criteria sums, episode sums and every env's generator."""
        return {
            "mj": self._get_mj_states(),
            "action": self.action.copy(),
            "prev_action": self.prev_action.copy(),
            "goal_pos": self.goal_pos.copy(),
            "goal_quat": self.goal_quat.copy(),
            "sums": self.sums.copy(),
            "episode": self.episode.state_dict(),
            "rngs": [g.bit_generator.state for g in self.rngs],
            "unstable_resets": self.unstable_resets,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._set_mj_states(state["mj"])
        for i, d in enumerate(self.datas):
            self._read(i, d)
        for key in ("action", "prev_action", "goal_pos", "goal_quat", "sums"):
            setattr(self, key, np.array(state[key], dtype=np.float64))
        self.episode.load_state_dict(state["episode"])
        for g, s in zip(self.rngs, state["rngs"], strict=True):
            g.bit_generator.state = s
        self.unstable_resets = int(state["unstable_resets"])
