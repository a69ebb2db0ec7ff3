"""What the native-MuJoCo robot VecEnvs (:mod:`morse.envs.go1`, :mod:`morse.envs.yam`) share: N ``MjData`` of
one ``MjModel`` stepped in a loop on the CPU, per-env generators, seeded resets, the automatic reset at the
end of a step, and saving and restoring every ``MjData``'s integration state.

A subclass sets ``name``, ``model``, ``datas``, ``rngs``, ``num_envs`` and ``device`` and implements
:meth:`_restart` (fresh episodes, each drawn from its env's generator) and :meth:`_observe`.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
import torch

from morse.tasks.vec_env import VecEnv, VecStep

_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
#: MuJoCo's warnings for a state it reset (bad qpos, qvel, qacc: adjacent in ``mjtWarning``).
BAD_STATE = slice(int(mujoco.mjtWarning.mjWARN_BADQPOS), int(mujoco.mjtWarning.mjWARN_BADQACC) + 1)


class MjBatch(VecEnv):
    """Base of the batched native-MuJoCo VecEnvs (see the module docstring)."""

    name: str
    model: mujoco.MjModel
    datas: list[mujoco.MjData]
    rngs: list[np.random.Generator]

    def _restart(self, idx: np.ndarray) -> None:
        """Fresh episodes in envs ``idx``, each drawn from its env's generator."""
        raise NotImplementedError

    def _observe(self, idx: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Observations ``[len(idx), D]`` of envs ``idx``."""
        raise NotImplementedError

    def _to_torch(self, x: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(x)).to(device=self.device, dtype=dtype)

    def reset(self, seeds: Sequence[int], env_ids: Sequence[int] | None = None) -> torch.Tensor:
        """Fresh episodes in ``env_ids`` (default all), the ``j``-th one drawn from ``seeds[j]``."""
        ids = list(range(self.num_envs)) if env_ids is None else [int(i) for i in env_ids]
        if len(seeds) != len(ids):
            raise ValueError(f"{self.name}: {len(seeds)} seeds for {len(ids)} envs")
        for i, s in zip(ids, seeds, strict=True):
            self.rngs[i] = np.random.default_rng(int(s))
        self._restart(np.asarray(ids, dtype=np.int64))
        return self._to_torch(self._observe(), torch.float32)

    def _finish_step(
        self,
        terms: torch.Tensor,
        terminated: np.ndarray,
        truncated: np.ndarray,
        success: np.ndarray,
        length: torch.Tensor,
        term_sums: torch.Tensor,
    ) -> VecStep:
        """Observe, restart the envs whose episode ended and pack the step (``[N]`` bool arrays)."""
        done = terminated | truncated
        final_obs = self._observe()
        obs = final_obs.copy()
        ended = np.flatnonzero(done)
        if len(ended):
            self._restart(ended)
            obs[ended] = self._observe(ended)
        return VecStep(
            obs=self._to_torch(obs, torch.float32),
            final_obs=self._to_torch(final_obs, torch.float32),
            terms=terms,
            terminated=self._to_torch(terminated, torch.bool),
            truncated=self._to_torch(truncated, torch.bool),
            success=self._to_torch(success, torch.bool),
            length=length,
            term_sums=term_sums,
        )

    def _get_mj_states(self) -> np.ndarray:
        """Each MjData's integration state (``mjSTATE_INTEGRATION``: time, qpos, qvel, controls, solver warm
        start), ``[N, size]``."""
        mj = np.zeros((self.num_envs, mujoco.mj_stateSize(self.model, _STATE)))
        for i, d in enumerate(self.datas):
            mujoco.mj_getState(self.model, d, mj[i], _STATE)
        return mj

    def _set_mj_states(self, mj: np.ndarray) -> None:
        """Restore :meth:`_get_mj_states` into every MjData and run a forward pass.

        Raises:
            ValueError: States of another number of envs.
        """
        if len(mj) != self.num_envs:
            raise ValueError(f"{self.name}: state of {len(mj)} envs for {self.num_envs}")
        for i, d in enumerate(self.datas):
            mujoco.mj_resetData(self.model, d)
            mujoco.mj_setState(self.model, d, np.asarray(mj[i], dtype=np.float64), _STATE)
            mujoco.mj_forward(self.model, d)
