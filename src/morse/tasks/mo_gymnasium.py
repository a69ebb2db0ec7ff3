"""MO-Gymnasium environments as MORSE tasks: the vector reward's components become the heuristic terms.

An MO-Gymnasium env returns its reward as a vector ``[K]`` from ``step`` (its size in
``env.unwrapped.reward_space``). A MORSE term is a function of ``(obs, action, next_obs, info)``, and the
runner, :class:`~morse.integrations.gymnasium.ShapedReward` and Gymnasium's vector envs all expect a scalar
reward, so :class:`VectorRewardInfo` moves the vector into ``info``: each term is the info key
``"mo/<name>"`` holding its component as a float. Info keys rather than closures keep the task picklable
(for ``env_backend="gym-async"``) and let a success test read the same values from ``Episode.infos``. The
wrapper returns the plain sum of the components as the scalar reward, which MORSE ignores: it trains on the
terms (and ``info["mo_reward"]`` keeps the vector exactly as the env returned it, float32).

The quirk this handles. Several MuJoCo envs of MO-Gymnasium add a shared amount to *every* component
(read from mo-gymnasium 1.3.3's ``envs/mujoco``):

* ``mo-hopper-v5`` / ``-v4``: the healthy reward (``info["reward_survive"]``; v4: ``healthy_reward``);
* ``mo-walker2d-v5`` / ``-v4``: the healthy reward;
* ``mo-humanoid-v5`` / ``-v4``: the healthy reward; v5 also the contact cost (``info["reward_contact"]``);
* ``mo-ant-v5`` / ``-v4``: the healthy reward; v5 also the contact cost;
* with ``cost_objective=False`` (``mo-hopper-2obj-v5``, ``mo-ant-2obj-v5``, ``mo-hopper-2d-v4``,
  ``mo-ant-2d-v4``) also the weighted control cost, which then has no component of its own.

With ``Σ_k w_k (r_k + b) = Σ_k w_k r_k + (Σ_k w_k) b`` the weight of the shared bonus ``b`` is tied to the sum
of all other weights, so MORSE could not weigh it on its own. ``bonus="split"`` (the default) subtracts each
shared amount from every component and adds it as a term of its own (``healthy``, ``contact``, ``ctrl``):
any weighting of the raw components is still expressible (``w_healthy = Σ_k w_k``), and the terms are the
separate objectives the env's docs describe (e.g. Hopper: ``forward`` = x-velocity, ``height`` = 10 · z
offset, ``ctrl`` = -Σa²). ``bonus="keep"`` leaves the components exactly as MO-Gymnasium returns them. The
split components are computed in float64 from the float32 vector, so they match the env's own values to
float32 precision. Envs not in the table add nothing shared; ``"split"`` leaves them as they are.

Component names come from the env's ``reward_names`` attribute when it has one (a convention for your own
MO envs), else from the table :data:`_NAMES` (the "Reward Space" section of each env's docs in
mo-gymnasium 1.3.3), else ``r0..rK-1``; ``names=`` overrides them.

Resuming: MO-Gymnasium's envs pickle as freshly constructed envs (``EzPickle``), so a checkpoint cannot hold
their mid-episode state; a resumed run restarts the episodes that were in progress (the trainer warns and
marks the row ``episodes_restarted``) rather than continuing from a wrong state.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from morse.tasks.task import Episode, Task, TaskError
from morse.utils.optional import require

#: Prefix of the info keys the terms read (``info["mo/forward"]``).
INFO_PREFIX = "mo/"
BONUS_MODES = ("split", "keep")

UnwrappedEnv = Any


def _env_key(u: UnwrappedEnv) -> str:
    """``"module:Class"`` of the unwrapped env, e.g. ``"mo_gymnasium.envs.mujoco.hopper_v5:MOHopperEnv"``."""
    return f"{type(u).__module__}:{type(u).__name__}"


def _mujoco_names(first: Sequence[str], cost: bool = True) -> Callable[[UnwrappedEnv], list[str]]:
    """Names of a MuJoCo env whose ``cost_objective`` flag (if any) appends a ``ctrl`` component."""
    return lambda u: [*first, "ctrl"] if getattr(u, "_cost_objective", cost) else list(first)


def _mountaincar_names(u: UnwrappedEnv) -> list[str]:
    names = ["time"]
    if not u.remove_move_penalty:
        names += ["move"] if u.merge_move_penalty else ["reverse", "forward"]
    return [*names, "speed"] if u.add_speed_objective else names


_MJ = "mo_gymnasium.envs.mujoco."
#: Component names by ``"module:Class"`` of the unwrapped env, as a function of that env (flags change them).
_NAMES: dict[str, Callable[[UnwrappedEnv], list[str]]] = {
    **{f"{_MJ}hopper_{v}:MOHopperEnv": _mujoco_names(["forward", "height"]) for v in ("v4", "v5")},
    **{f"{_MJ}ant_{v}:MOAntEnv": _mujoco_names(["x_velocity", "y_velocity"]) for v in ("v4", "v5")},
    **{f"{_MJ}walker2d_{v}:MOWalker2dEnv": _mujoco_names(["forward"]) for v in ("v4", "v5")},
    **{f"{_MJ}humanoid_{v}:MOHumanoidEnv": _mujoco_names(["forward"]) for v in ("v4", "v5")},
    **{f"{_MJ}half_cheetah_{v}:MOHalfCheehtahEnv": _mujoco_names(["forward"]) for v in ("v4", "v5")},
    **{f"{_MJ}swimmer_{v}:MOSwimmerEnv": _mujoco_names(["forward"]) for v in ("v4", "v5")},
    **{f"{_MJ}reacher_{v}:MOReacherEnv": lambda u: [f"target{i}" for i in range(1, 5)] for v in ("v4", "v5")},
    "mo_gymnasium.envs.mountain_car.mountain_car:MOMountainCar": _mountaincar_names,
    "mo_gymnasium.envs.deep_sea_treasure.deep_sea_treasure:DeepSeaTreasure": lambda u: ["treasure", "time"],
    "mo_gymnasium.envs.resource_gathering.resource_gathering:ResourceGathering": (
        lambda u: ["enemy", "gold", "diamond"]
    ),
    "mo_gymnasium.envs.four_room.four_room:FourRoom": lambda u: ["blue", "green", "red"],
    "mo_gymnasium.envs.minecart.minecart:Minecart": lambda u: ["ore1", "ore2", "fuel"],
    "mo_gymnasium.envs.fishwood.fishwood:FishWood": lambda u: ["wood", "fish"],
    "mo_gymnasium.envs.breakable_bottles.breakable_bottles:BreakableBottles": (
        lambda u: ["time", "bottles", "potential"]
    ),
    "mo_gymnasium.envs.lunar_lander.lunar_lander:MOLunarLander": (
        lambda u: ["landing", "shaping", "main_fuel", "side_fuel"]
    ),
}

#: Amounts an env adds to every component: ``key -> (names(u), values(u, info, action))``. Read from
#: mo-gymnasium 1.3.3; ``ctrl`` is shared only with ``cost_objective=False``.
Shared = tuple[Callable[[UnwrappedEnv], list[str]], Callable[[UnwrappedEnv, dict, Any], list[float]]]


def _no_cost(u: UnwrappedEnv) -> bool:
    return not getattr(u, "_cost_objective", True)


def _shared(
    healthy: Callable[[UnwrappedEnv, dict], float],
    contact: bool = False,
    ctrl: Callable[[UnwrappedEnv, dict, Any], float] | None = None,
) -> Shared:
    def names(u: UnwrappedEnv) -> list[str]:
        return ["healthy"] + (["contact"] if contact else []) + (["ctrl"] if ctrl and _no_cost(u) else [])

    def values(u: UnwrappedEnv, info: dict, action: Any) -> list[float]:
        out = [float(healthy(u, info))]
        if contact:
            out.append(float(info["reward_contact"]))
        if ctrl and _no_cost(u):
            out.append(float(ctrl(u, info, action)))
        return out

    return names, values


def _survive(u: UnwrappedEnv, info: dict) -> float:
    return info["reward_survive"]


def _healthy_attr(u: UnwrappedEnv, info: dict) -> float:
    return u.healthy_reward  # what the MO env adds, evaluated on the same post-step state


def _info_ctrl(u: UnwrappedEnv, info: dict, action: Any) -> float:
    return info["reward_ctrl"]


def _hopper_v4_ctrl(u: UnwrappedEnv, info: dict, action: Any) -> float:
    return -u._ctrl_cost_weight * float(np.sum(np.square(action)))  # v4's info has no reward_ctrl


_SHARED: dict[str, Shared] = {
    f"{_MJ}hopper_v5:MOHopperEnv": _shared(_survive, ctrl=_info_ctrl),
    f"{_MJ}hopper_v4:MOHopperEnv": _shared(_healthy_attr, ctrl=_hopper_v4_ctrl),
    f"{_MJ}walker2d_v5:MOWalker2dEnv": _shared(_healthy_attr),
    f"{_MJ}walker2d_v4:MOWalker2dEnv": _shared(_healthy_attr),
    f"{_MJ}humanoid_v5:MOHumanoidEnv": _shared(_healthy_attr, contact=True),
    f"{_MJ}humanoid_v4:MOHumanoidEnv": _shared(_healthy_attr),
    f"{_MJ}ant_v5:MOAntEnv": _shared(_survive, contact=True, ctrl=_info_ctrl),
    f"{_MJ}ant_v4:MOAntEnv": _shared(_survive, ctrl=_info_ctrl),
}


def reward_dim(env: gym.Env, env_id: str) -> int:
    """``K``, the size of the env's ``reward_space``.

    Raises:
        TaskError: The env has no ``reward_space`` (not a multi-objective env) or it is not a 1-D Box.
    """
    space = getattr(env.unwrapped, "reward_space", None)
    if space is None:
        raise TaskError(
            f"from_mo_gymnasium: {env_id!r} has no reward_space: it is not a multi-objective env; "
            f"declare a morse.Task with its terms instead"
        )
    shape = getattr(space, "shape", None)
    if shape is None or len(shape) != 1 or shape[0] < 1:
        raise TaskError(f"from_mo_gymnasium: {env_id!r} has reward_space {space}; expected a 1-D Box")
    return int(shape[0])


def component_names(env: gym.Env) -> list[str] | None:
    """The env's own names for its K components (``reward_names``, else :data:`_NAMES`), or None."""
    u = env.unwrapped
    own = getattr(u, "reward_names", None)
    if own is not None:
        return [str(n) for n in own]
    fn = _NAMES.get(_env_key(u))
    return None if fn is None else fn(u)


def shared_names(env: gym.Env) -> list[str]:
    """Names of the amounts the env adds to every component (empty for envs without any)."""
    spec = _SHARED.get(_env_key(env.unwrapped))
    return [] if spec is None else spec[0](env.unwrapped)


class VectorRewardInfo(gym.Wrapper):
    """Puts an MO env's vector reward into ``info`` as one float per term; the reward becomes its sum.

    Args:
        env: An MO-Gymnasium env (``mo_gymnasium.make(...)``); ``step`` returns a reward ``[K]``.
        names: The K component names (info keys ``"mo/<name>"``).
        bonus: ``"split"``: subtract the shared amounts (:data:`_SHARED`) from every component and add them
            as terms of their own; ``"keep"``: the components as the env returns them.

    ``info`` gains ``"mo_reward"`` (the env's vector, ``[K]`` float32) and ``"mo/<name>"`` for each term.

    Raises:
        TaskError: A step returns a reward of another size than ``len(names)`` (naming the env).
    """

    def __init__(self, env: gym.Env, names: Sequence[str], bonus: str = "split") -> None:
        super().__init__(env)
        self.names = list(names)
        self._shared = _SHARED.get(_env_key(env.unwrapped)) if bonus == "split" else None
        self.shared_names = self._shared[0](env.unwrapped) if self._shared else []
        self.term_names = self.names + self.shared_names
        self._keys = [INFO_PREFIX + n for n in self.names]
        self._shared_keys = [INFO_PREFIX + n for n in self.shared_names]

    def __getstate__(self) -> dict[str, Any]:
        # MO-Gymnasium's envs are EzPickle: unpickled, they come back freshly constructed, not mid-episode
        # (e.g. MOMountainCar without its ``state``). Refusing to pickle makes a checkpoint record "cannot be
        # saved", so a resumed run restarts these episodes (and says so) instead of continuing a wrong state.
        raise TypeError(
            f"{type(self).__name__}({getattr(self.env.spec, 'id', '?')}) cannot be pickled mid-episode: "
            f"MO-Gymnasium envs unpickle as fresh envs"
        )

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, vec, terminated, truncated, info = self.env.step(action)
        raw = np.asarray(vec)
        if raw.shape != (len(self.names),):
            spec = getattr(self.env, "spec", None)
            raise TaskError(
                f"{getattr(spec, 'id', type(self.env.unwrapped).__name__)}: step returned a reward of shape "
                f"{raw.shape}, expected ({len(self.names)},) for components {self.names}"
            )
        comps = raw.astype(np.float64)
        info = dict(info)
        if self._shared:
            shared = self._shared[1](self.env.unwrapped, info, action)
            comps = comps - sum(shared)
            info.update(zip(self._shared_keys, shared, strict=True))
        info.update(zip(self._keys, comps.tolist(), strict=True))
        info["mo_reward"] = raw.copy()
        return obs, float(raw.sum()), terminated, truncated, info


class MakeMOEnv:
    """``make_env`` of an MO-Gymnasium task: a picklable callable (no closure), for async vector envs.

    Args:
        env_id: MO-Gymnasium id, e.g. ``"mo-hopper-v5"``.
        names: The K component names.
        bonus: See :class:`VectorRewardInfo`.
        max_episode_steps: Time limit (None: the id's registered one).
        make_kwargs: Passed to ``mo_gymnasium.make``.
    """

    def __init__(
        self,
        env_id: str,
        names: Sequence[str],
        bonus: str,
        max_episode_steps: int | None,
        make_kwargs: Mapping[str, Any],
    ) -> None:
        self.env_id, self.names, self.bonus = env_id, list(names), bonus
        self.max_episode_steps, self.make_kwargs = max_episode_steps, dict(make_kwargs)

    def __call__(self) -> VectorRewardInfo:
        return VectorRewardInfo(
            _make(self.env_id, self.max_episode_steps, self.make_kwargs), self.names, self.bonus
        )


def _make(env_id: str, max_episode_steps: int | None, make_kwargs: Mapping[str, Any]) -> gym.Env:
    """``mo_gymnasium.make`` with errors that name the id (and the extra to install)."""
    mo_gym = require("mo_gymnasium", "mo", "morse.Task.from_mo_gymnasium")
    kwargs = dict(make_kwargs)
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = int(max_episode_steps)
    try:
        return mo_gym.make(env_id, **kwargs)
    except gym.error.Error as exc:  # NameNotFound, VersionNotFound, DependencyNotInstalled, ...
        raise TaskError(
            f"from_mo_gymnasium: cannot make env {env_id!r}: {type(exc).__name__}: {exc}"
        ) from exc
    except TypeError as exc:  # an unknown keyword argument of the env's constructor
        raise TaskError(
            f"from_mo_gymnasium: {env_id!r} rejected the arguments {sorted(kwargs)}: {exc}"
        ) from exc


def _check_names(names: Sequence[str], k: int, env_id: str, shared: list[str], given: bool) -> list[str]:
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise TaskError(f"from_mo_gymnasium: names must be a sequence of {k} strings, got {names!r}")
    out = list(names)
    if len(out) != k:
        raise TaskError(
            f"from_mo_gymnasium: {env_id!r} has {k} reward components, but {len(out)} names were "
            f"{'given' if given else 'found'}: {out}"
        )
    bad = [n for n in out if not isinstance(n, str) or not n or n == "task"]
    if bad:
        raise TaskError(
            f"from_mo_gymnasium: invalid component names {bad} for {env_id!r} ('task' is reserved)"
        )
    clash = sorted({n for n in out if out.count(n) > 1} | (set(out) & set(shared)))
    if clash:
        raise TaskError(
            f"from_mo_gymnasium: names {clash} of {env_id!r} are repeated or clash with the split "
            f"shared terms {shared}; give other names (or bonus='keep')"
        )
    return out


def task_from_mo_gymnasium(
    env_id: str,
    success: Callable[[Episode], Any],
    max_episode_steps: int | None = None,
    names: Sequence[str] | None = None,
    oracle: Mapping[str, float] | None = None,
    *,
    bonus: str = "split",
    **make_kwargs: Any,
) -> Task:
    """A :class:`~morse.tasks.task.Task` whose terms are the components of an MO-Gymnasium env's reward.

    Builds one env to read ``K`` and the names, then closes it.

    Args:
        env_id: MO-Gymnasium id (e.g. ``"mo-hopper-v5"``, ``"mo-mountaincar-v0"``).
        success: ``fn(episode) -> bool``; ``episode.terms[name]`` is the per-step component ``[L]`` and
            ``episode.infos[t]["mo_reward"]`` the env's vector.
        max_episode_steps: Time limit (None: the one the id registers; some MO envs have none).
        names: The K component names (default: the env's, else ``r0..rK-1``).
        oracle: Hand-tuned weights by term name (and ``"task"``) for the Oracle baseline.
        bonus: ``"split"`` (default) or ``"keep"``: see the module docstring.
        **make_kwargs: Passed to ``mo_gymnasium.make`` (e.g. ``cost_objective=False``).

    Raises:
        ImportError: mo-gymnasium is not installed (names the ``mo`` extra).
        TaskError: Unknown id, rejected arguments, an env without ``reward_space``, names of the wrong count
            or clashing, a bad ``bonus`` (each message names the culprit).
    """
    if bonus not in BONUS_MODES:
        raise TaskError(f"from_mo_gymnasium: bonus must be one of {BONUS_MODES}, got {bonus!r}")
    if max_episode_steps is not None and int(max_episode_steps) < 1:
        raise TaskError(f"from_mo_gymnasium: max_episode_steps must be >= 1, got {max_episode_steps}")
    probe = _make(env_id, max_episode_steps, make_kwargs)
    try:
        k = reward_dim(probe, env_id)
        shared = shared_names(probe) if bonus == "split" else []
        found = component_names(probe)
        if names is not None:
            comp = _check_names(names, k, env_id, shared, given=True)
        elif found is not None and len(found) == k:
            comp = _check_names(found, k, env_id, shared, given=False)
        else:  # unknown env, or flags the table does not cover
            comp = [f"r{i}" for i in range(k)]
    finally:
        probe.close()
    make_env = MakeMOEnv(env_id, comp, bonus, max_episode_steps, make_kwargs)
    terms = {n: INFO_PREFIX + n for n in comp + shared}
    return Task(
        name=env_id,
        make_env=make_env,
        terms=terms,
        success=success,
        oracle=oracle,
        description=f"MO-Gymnasium {env_id}: {k} reward components"
        + (f" + shared {shared}" if shared else ""),
    )
