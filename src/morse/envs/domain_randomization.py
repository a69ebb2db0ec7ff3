"""Domain randomisation for Gymnasium's MuJoCo envs: masses, friction and joint damping drawn per episode.

Stage 2 of the paper's two-stage pipeline (App. "Applying MORSE to real-world robotic training") trains the
final policy under domain randomisation with the weights stage 1 found without it.
:class:`DomainRandomization` rescales the model's parameters at every ``reset``, each element by its own
factor drawn uniformly from a range, always relative to the nominal (as-loaded) values, so they never drift
and stay within ``[lo, hi] x nominal``:

* ``mass``: each body's mass and, by the same factor, its rotational inertia (the body's density scaled);
* ``friction``: each geom's sliding friction (``geom_friction[:, 0]``; MuJoCo combines a contact's two
  geoms by their maximum);
* ``damping``: each degree of freedom's joint damping (zero stays zero, e.g. Hopper's free root).

Derived constants (subtree masses, ...) are recomputed with ``mj_setConst``. The default ranges are ours,
not the paper's (its quadcopter randomises mass and initial pose; it gives no ranges for Hopper).

Seeding: draws come from ``numpy.random.default_rng([seed, reset_seed])`` from each ``reset(seed=...)`` on,
and continue that stream over unseeded resets, so the parameters are a function of the wrapper's ``seed``
and the env's reset seeds: parallel envs with distinct reset seeds draw distinct parameters, and a rerun
draws the same ones. Before any seeded reset the stream is ``default_rng(seed)``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import gymnasium as gym
import numpy as np

from morse.tasks.task import Task, TaskError

Range = tuple[float, float] | None

#: Default ranges (multiplicative factors of the nominal values).
DEFAULT_MASS: Range = (0.8, 1.2)
DEFAULT_FRICTION: Range = (0.7, 1.3)
DEFAULT_DAMPING: Range = (0.7, 1.3)


def _check_range(name: str, r: Range) -> Range:
    if r is None:
        return None
    try:
        lo, hi = (float(x) for x in r)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"domain randomisation: {name} must be (lo, hi) or None, got {r!r}") from exc
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise ValueError(f"domain randomisation: {name} range must satisfy 0 < lo <= hi, got {r!r}")
    return lo, hi


class DomainRandomization(gym.Wrapper):
    """Draws new masses, friction and damping (factors of the nominal values) at every ``reset``.

    Args:
        env: A Gymnasium MuJoCo env (its ``unwrapped.model`` is changed in place).
        seed: Seed of the draws (see the module docstring).
        mass: Range of the per-body mass (and inertia) factors, or None to leave masses nominal.
        friction: Range of the per-geom sliding-friction factors, or None.
        damping: Range of the per-dof damping factors, or None.

    ``reset``'s ``info`` gains ``"domain"``: the factors drawn for this episode (``mass [nbody]``,
    ``friction [ngeom]``, ``damping [nv]``, for the randomised quantities).

    Raises:
        ValueError: ``env`` is not a MuJoCo env, or a range is not ``0 < lo <= hi``.
    """

    def __init__(
        self,
        env: gym.Env,
        seed: int = 0,
        mass: Range = DEFAULT_MASS,
        friction: Range = DEFAULT_FRICTION,
        damping: Range = DEFAULT_DAMPING,
    ) -> None:
        super().__init__(env)
        model = getattr(env.unwrapped, "model", None)
        if model is None or not hasattr(model, "body_mass"):
            raise ValueError(f"DomainRandomization needs a MuJoCo env (with .model), got {env.unwrapped}")
        self.seed = int(seed)
        self.ranges = {
            "mass": _check_range("mass", mass),
            "friction": _check_range("friction", friction),
            "damping": _check_range("damping", damping),
        }
        self.nominal = {
            "body_mass": model.body_mass.copy(),
            "body_inertia": model.body_inertia.copy(),
            "geom_friction": model.geom_friction.copy(),
            "dof_damping": model.dof_damping.copy(),
        }
        self._sizes = {"mass": model.nbody, "friction": model.ngeom, "damping": model.nv}
        self._rng = np.random.default_rng(self.seed)
        self.factors: dict[str, np.ndarray] = {}

    def __getstate__(self) -> dict[str, Any]:
        # Gymnasium's MuJoCo envs are EzPickle: unpickled, they come back fresh with the nominal model, so a
        # pickle could not hold this episode's parameters; a checkpoint then restarts the episode instead.
        raise TypeError(
            "DomainRandomization envs cannot be pickled mid-episode (the MuJoCo model is not kept)"
        )

    def _apply(self, factors: dict[str, np.ndarray]) -> None:
        model, nom = self.env.unwrapped.model, self.nominal
        mass = factors.get("mass", np.ones(self._sizes["mass"]))
        model.body_mass[:] = nom["body_mass"] * mass
        model.body_inertia[:] = nom["body_inertia"] * mass[:, None]
        model.geom_friction[:] = nom["geom_friction"]
        model.geom_friction[:, 0] *= factors.get("friction", 1.0)
        model.dof_damping[:] = nom["dof_damping"] * factors.get("damping", 1.0)
        import mujoco  # present: the env is a MuJoCo env

        mujoco.mj_setConst(model, self.env.unwrapped.data)

    def draw(self) -> dict[str, np.ndarray]:
        """The next episode's factors (advances the stream): quantity -> ``[n]``."""
        return {
            q: self._rng.uniform(r[0], r[1], size=self._sizes[q])
            for q, r in self.ranges.items()
            if r is not None
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        if seed is not None:
            self._rng = np.random.default_rng([self.seed, int(seed)])
        self.factors = self.draw()
        self._apply(self.factors)
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, {**info, "domain": {q: f.copy() for q, f in self.factors.items()}}

    def restore(self) -> None:
        """Put the nominal parameters back (until the next ``reset``)."""
        self.factors = {}
        self._apply({})

    def close(self) -> None:
        self.restore()
        super().close()


class MakeRandomizedEnv:
    """``make_env`` of a randomised task: the task's own ``make_env`` wrapped (picklable, no closure)."""

    def __init__(self, make_env: Any, seed: int, ranges: dict[str, Range]) -> None:
        self.make_env, self.seed, self.ranges = make_env, seed, ranges

    def __call__(self) -> DomainRandomization:
        return DomainRandomization(self.make_env(), self.seed, **self.ranges)


def with_domain_randomization(
    task: Task,
    seed: int = 0,
    mass: Range = DEFAULT_MASS,
    friction: Range = DEFAULT_FRICTION,
    damping: Range = DEFAULT_DAMPING,
    name: str | None = None,
) -> Task:
    """A copy of ``task`` whose envs are randomised per episode (same terms, success, bounds, oracle).

    Args:
        task: A task on a Gymnasium MuJoCo env (e.g. ``make_task("hopper")``).
        seed: Seed of the draws (each env's stream also follows its reset seeds).
        mass: See :class:`DomainRandomization`.
        friction: See :class:`DomainRandomization`.
        damping: See :class:`DomainRandomization`.
        name: The copy's name (default ``"<task>-dr"``).

    Raises:
        TaskError: The task's env is not a MuJoCo env, or a range is invalid (naming the task).
    """
    if not callable(getattr(task, "make_env", None)):
        raise TaskError(f"task {task.name!r}: domain randomisation wraps make_env, and the task has none")
    ranges = {"mass": mass, "friction": friction, "damping": damping}
    make_env = MakeRandomizedEnv(task.make_env, int(seed), ranges)
    try:
        make_env().close()  # fail now, naming the task, rather than inside the first rollout
    except ValueError as exc:
        raise TaskError(f"task {task.name!r}: {exc}") from exc
    randomised = ", ".join(q for q, r in ranges.items() if r)
    return dataclasses.replace(
        task,
        name=name or f"{task.name}-dr",
        make_env=make_env,
        description=f"{task.description} (domain-randomised: {randomised})",
        defaults=dict(task.defaults),
    )
