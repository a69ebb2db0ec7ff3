"""``go1-13obj``: the Go1 velocity task (:mod:`morse.envs.go1`) with all 13 reward terms of mjlab's
``Mjlab-Velocity-Flat-Unitree-Go1`` (:mod:`morse.envs.go1_mjlab_terms`), beyond the paper's nine.

The robot, commands, resets, terminations, observations and success criteria are :class:`Go1Envs`'s; the
model adds a net-force contact sensor per foot. The foot terms read, at the end of each control step, the
foot sites' heights above the (flat) ground and their world-frame horizontal velocities, the feet's contact
state and force of the last physics step and the air timers (mjlab's ``foot_height_scan``, site velocities
and ``feet_ground_contact``); ``angular_momentum`` reads the model's own ``root_angmom`` sensor (the trunk
subtree's angular momentum). As mjlab's, these readings come from the last physics step's forward pass.
"""

from __future__ import annotations

from typing import Any, ClassVar

import mujoco
import numpy as np
import torch

from morse.envs.go1 import Criteria, Go1Envs, Go1Params
from morse.envs.go1_mjlab_terms import TERMS_13OBJ, FeetState, MjlabTermParams, mjlab_raw_terms, update_peaks
from morse.envs.go1_model import JOINT_NAMES, LEGS, build_model
from morse.envs.mjlab_assets import soft_limits


class Go1MjlabEnvs(Go1Envs):
    """N Go1s stepped together with mjlab's 13 terms (see the module docstring).

    Args:
        num_envs: N.
        seed: Seeds the first episodes' generators.
        device: Where every output lives (the simulation runs on the CPU).
        n_obj: 13 (the only term set of this class).
        params: Constants.
        criteria: The success test.
        term_params: mjlab's term constants.
    """

    TERMS: ClassVar[dict[int, tuple[str, ...]]] = {13: TERMS_13OBJ}

    def __init__(
        self,
        num_envs: int,
        seed: int = 0,
        device: str | torch.device = "cpu",
        n_obj: int = 13,
        params: Go1Params | None = None,
        criteria: Criteria | None = None,
        term_params: MjlabTermParams | None = None,
    ) -> None:
        self.tp = term_params or MjlabTermParams()
        self.peak = np.zeros((num_envs, 4))  # before the base class's first resets clear it
        super().__init__(num_envs, seed, device, n_obj, params, criteria)
        m = self.model
        self._sites = [m.site(leg).id for leg in LEGS]
        self._force_adr = [int(m.sensor(f"{leg}_foot_force").adr[0]) for leg in LEGS]
        self._angmom_adr = int(m.sensor("root_angmom").adr[0])
        self._limits = soft_limits(np.array([m.jnt_range[m.joint(n).id] for n in JOINT_NAMES]))
        self._is_calf = np.array([n.endswith("_calf_joint") for n in JOINT_NAMES])
        n = num_envs
        self.foot_height, self.foot_vel = np.zeros((n, 4)), np.zeros((n, 4, 2))
        self.foot_force, self.angmom = np.zeros((n, 4)), np.zeros((n, 3))
        self._vel6 = np.zeros(6)

    def _build_model(self, task: str) -> mujoco.MjModel:
        return build_model(self.p.sim, task, foot_forces=True)

    def _after_physics(self, i: int, d: mujoco.MjData) -> None:
        for f, (site, adr) in enumerate(zip(self._sites, self._force_adr, strict=True)):
            self.foot_height[i, f] = d.site_xpos[site, 2]
            # flg_local = 0: (angular, linear) velocity in the world frame, from the last forward pass.
            mujoco.mj_objectVelocity(self.model, d, mujoco.mjtObj.mjOBJ_SITE, site, self._vel6, 0)
            self.foot_vel[i, f] = self._vel6[3:5]
            self.foot_force[i, f] = np.linalg.norm(d.sensordata[adr : adr + 3])
        self.angmom[i] = d.sensordata[self._angmom_adr : self._angmom_adr + 3]

    def _restart(self, idx: np.ndarray) -> None:
        super()._restart(idx)
        self.peak[idx] = 0.0

    def _raw_terms(self, a: np.ndarray) -> dict[str, np.ndarray]:
        """Advance the air timers and the peak swing heights; mjlab's 13 raw terms of the step."""
        self._update_air()
        feet = FeetState(
            found=self._found[:, -1],
            height=self.foot_height,
            vel_xy=self.foot_vel,
            force=self.foot_force,
            first_contact=self.air.first_contact(self.p.dt),
            current_air=self.air.current_air,
        )
        scored, self.peak = update_peaks(self.peak, feet)
        cmd = self.commands.vel
        return mjlab_raw_terms(
            self.qpos,
            self.qvel,
            a,
            self.prev_action,
            cmd,
            feet,
            scored,
            self.angmom,
            self.default_pos,
            self._limits,
            self._is_calf,
            self.tp,
        )

    def state_dict(self) -> dict[str, Any]:
        """:meth:`Go1Envs.state_dict` and the peak swing heights."""
        return {**super().state_dict(), "peak": self.peak.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.peak = np.array(state["peak"], dtype=np.float64)
