"""Saving and restoring one environment's state mid-episode, so that a checkpoint taken between two rollouts
resumes the episodes in progress bit for bit.

* Gymnasium's MuJoCo envs (classes of ``gymnasium.envs.mujoco``, wrapped only by ``TimeLimit`` /
  ``OrderEnforcing`` / ``PassiveEnvChecker``): the simulator's full integration state (``mj_getState`` with
  ``mjSTATE_INTEGRATION``: time, ``qpos``, ``qvel``, ``act``, the solver's warm start, controls, applied
  forces, mocap), the env's ``np_random`` state and the wrappers' counters (``TimeLimit``'s elapsed steps).
  Restored in place, so :class:`morse.envs.batched_mujoco.BatchedLocomotion` keeps stepping the same objects.
* Any other env: the whole (wrapped) env pickled; restoring replaces the env object.
* An env that does not pickle, or pickles only its constructor arguments (``gymnasium.utils.EzPickle``,
  e.g. MO-Gymnasium's envs): no state (:func:`get_env_state` returns None); the caller restarts its
  episodes.
"""

from __future__ import annotations

import pickle
from typing import Any

import gymnasium as gym
import numpy as np

#: Wrappers whose whole state is in :data:`_WRAPPER_FIELDS` (the MuJoCo path requires nothing else).
_WRAPPER_FIELDS = {
    "TimeLimit": ("_elapsed_steps",),
    "OrderEnforcing": ("_has_reset",),
    "PassiveEnvChecker": ("checked_reset", "checked_step", "checked_render"),
}


def _wrappers(env: gym.Env) -> list[gym.Wrapper] | None:
    """The wrapper chain outside-in, or None if a wrapper outside :data:`_WRAPPER_FIELDS` is in it."""
    chain: list[gym.Wrapper] = []
    e = env
    while isinstance(e, gym.Wrapper):
        if type(e).__name__ not in _WRAPPER_FIELDS:
            return None
        chain.append(e)
        e = e.env
    return chain


def _mujoco(env: gym.Env) -> tuple[Any, list[gym.Wrapper]] | None:
    """``(mujoco module, wrapper chain)`` when ``env`` takes the MuJoCo path, else None."""
    raw = env.unwrapped
    if not type(raw).__module__.startswith("gymnasium.envs.mujoco") or not hasattr(raw, "data"):
        return None
    chain = _wrappers(env)
    if chain is None:
        return None
    import mujoco

    return mujoco, chain


def get_env_state(env: gym.Env) -> dict[str, Any] | None:
    """The state of ``env`` as :func:`set_env_state` takes it, or None when it cannot be saved.

    Reads only: the env is left exactly as it was.
    """
    mj = _mujoco(env)
    if mj is not None:
        mujoco, chain = mj
        raw = env.unwrapped
        sig = mujoco.mjtState.mjSTATE_INTEGRATION
        sim = np.empty(mujoco.mj_stateSize(raw.model, sig), dtype=np.float64)
        mujoco.mj_getState(raw.model, raw.data, sim, sig)
        wrappers = [
            {f: getattr(w, f) for f in _WRAPPER_FIELDS[type(w).__name__] if hasattr(w, f)} for w in chain
        ]
        return {
            "kind": "mujoco",
            "sim": sim,
            "rng": raw.np_random.bit_generator.state,
            "seed": getattr(raw, "_np_random_seed", None),
            "wrappers": wrappers,
        }
    if _ez_pickled(env):
        return None
    try:
        return {"kind": "pickle", "env": pickle.dumps(env)}
    except Exception:  # any pickling failure means "cannot be saved"
        return None


def _ez_pickled(env: Any) -> bool:
    """Some layer of ``env`` is a ``gymnasium.utils.EzPickle``: it pickles as its constructor arguments, so
    unpickling builds a fresh env and the episode in progress would be lost, not saved (MO-Gymnasium's
    envs, Gymnasium's Box2D and MuJoCo envs)."""
    from gymnasium.utils import EzPickle

    layer = env
    while layer is not None:
        if isinstance(layer, EzPickle):
            return True
        layer = getattr(layer, "env", None)
    return False


def set_env_state(env: gym.Env, state: dict[str, Any]) -> gym.Env:
    """Put ``env`` into ``state`` (from :func:`get_env_state` on an alike env).

    Returns:
        The env to use from now on: ``env`` itself (MuJoCo, restored in place) or the unpickled env.

    Raises:
        ValueError: ``state`` was taken from an env of another kind or layout.
    """
    if state["kind"] == "pickle":
        return pickle.loads(state["env"])
    mj = _mujoco(env)
    if mj is None:
        raise ValueError(f"a MuJoCo state cannot be restored into {env}")
    mujoco, chain = mj
    raw = env.unwrapped
    sig = mujoco.mjtState.mjSTATE_INTEGRATION
    if state["sim"].shape != (mujoco.mj_stateSize(raw.model, sig),) or len(state["wrappers"]) != len(chain):
        raise ValueError(f"the saved MuJoCo state does not fit {env} (another model or wrapper chain)")
    mujoco.mj_setState(raw.model, raw.data, np.asarray(state["sim"], dtype=np.float64), sig)
    raw.np_random.bit_generator.state = state["rng"]
    if state["seed"] is not None:
        raw._np_random_seed = state["seed"]
    for w, fields in zip(chain, state["wrappers"], strict=True):
        for f, v in fields.items():
            setattr(w, f, v)
    return env
