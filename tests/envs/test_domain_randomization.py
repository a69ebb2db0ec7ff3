"""Domain randomisation: per-episode masses, friction and damping, deterministic given the seeds, always
within range of the nominal values, restored on request."""

from __future__ import annotations

import pickle

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest

import morse
from morse.envs.domain_randomization import DomainRandomization, with_domain_randomization
from morse.tasks.task import TaskError

pytest.importorskip("mujoco")

RANGES = {"mass": (0.8, 1.2), "friction": (0.5, 1.5), "damping": (0.7, 1.3)}


def _hopper(seed: int = 0, **ranges) -> DomainRandomization:
    return DomainRandomization(gym.make("Hopper-v5"), seed, **{**RANGES, **ranges})


def _params(env: DomainRandomization) -> dict[str, np.ndarray]:
    m = env.unwrapped.model
    return {
        "mass": m.body_mass.copy(),
        "inertia": m.body_inertia.copy(),
        "friction": m.geom_friction.copy(),
        "damping": m.dof_damping.copy(),
    }


def _trajectory(env: gym.Env, seed: int, steps: int = 30) -> np.ndarray:
    env.reset(seed=seed)
    return np.array([env.step(np.full(3, 0.5, dtype=np.float32))[0] for _ in range(steps)])


def test_deterministic_given_the_seeds():
    a, b = _hopper(seed=3), _hopper(seed=3)
    for reset_seed in (0, None, None, 11):
        ia, ib = a.reset(seed=reset_seed)[1], b.reset(seed=reset_seed)[1]
        for q in RANGES:
            np.testing.assert_array_equal(ia["domain"][q], ib["domain"][q])
        for k, v in _params(a).items():
            np.testing.assert_array_equal(v, _params(b)[k])
    np.testing.assert_array_equal(_trajectory(a, 5), _trajectory(b, 5))


def test_parameters_change_between_episodes_and_with_seeds():
    env = _hopper(seed=0)
    draws = [env.reset(seed=s)[1]["domain"]["mass"] for s in (0, None, None)]
    draws += [env.reset(seed=1)[1]["domain"]["mass"], _hopper(seed=1).reset(seed=0)[1]["domain"]["mass"]]
    for i in range(len(draws)):
        for j in range(i + 1, len(draws)):
            assert not np.allclose(draws[i][1:], draws[j][1:]), (i, j)  # body 0 is the world
    # and the physics follows the parameters
    nominal = _trajectory(gym.make("Hopper-v5"), 5)
    assert not np.allclose(_trajectory(_hopper(seed=0), 5), nominal, atol=1e-3)


def test_parameters_stay_within_range_of_nominal_and_are_restored():
    env = _hopper(seed=0)
    nominal = _params(env)
    for s in range(30):
        info = env.reset(seed=s if s % 3 == 0 else None)[1]
        p, f = _params(env), info["domain"]
        for q, (lo, hi) in RANGES.items():
            assert np.all((f[q] >= lo) & (f[q] <= hi))
        np.testing.assert_allclose(p["mass"], nominal["mass"] * f["mass"])  # relative to nominal: no drift
        np.testing.assert_allclose(p["inertia"], nominal["inertia"] * f["mass"][:, None])
        np.testing.assert_allclose(p["friction"][:, 0], nominal["friction"][:, 0] * f["friction"])
        np.testing.assert_array_equal(p["friction"][:, 1:], nominal["friction"][:, 1:])  # torsional, rolling
        np.testing.assert_allclose(p["damping"], nominal["damping"] * f["damping"])
        assert np.all(p["damping"][:3] == 0.0)  # the free root has no damping to scale
        # derived constants follow the new masses
        np.testing.assert_allclose(env.unwrapped.model.body_subtreemass[0], p["mass"].sum())
    env.restore()
    for k, v in _params(env).items():
        np.testing.assert_array_equal(v, nominal[k])
    env.reset(seed=0)
    env.close()
    for k, v in _params(env).items():
        np.testing.assert_array_equal(v, nominal[k])


def test_a_quantity_left_out_stays_nominal():
    env = _hopper(seed=0, mass=None, damping=None)
    nominal = _params(env)
    info = env.reset(seed=0)[1]
    assert set(info["domain"]) == {"friction"}
    np.testing.assert_array_equal(_params(env)["mass"], nominal["mass"])
    np.testing.assert_array_equal(_params(env)["damping"], nominal["damping"])
    assert not np.array_equal(_params(env)["friction"], nominal["friction"])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"mass": (0.0, 1.2)}, r"mass range must satisfy 0 < lo <= hi, got \(0.0, 1.2\)"),
        ({"friction": (1.5, 0.5)}, r"friction range must satisfy 0 < lo <= hi"),
        ({"damping": "wide"}, r"damping must be \(lo, hi\) or None, got 'wide'"),
    ],
)
def test_bad_ranges_name_the_quantity(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _hopper(**kwargs)


def test_non_mujoco_envs_are_refused():
    with pytest.raises(ValueError, match="needs a MuJoCo env"):
        DomainRandomization(gym.make("CartPole-v1"))
    with pytest.raises(TaskError, match=r"task 'cartpole-mo': DomainRandomization needs a MuJoCo env"):
        with_domain_randomization(morse.make_task("cartpole-mo"))


def test_randomised_task_keeps_the_task_and_is_not_batched_or_pickled_mid_episode():
    from morse.envs.batched_mujoco import batched_or_none
    from morse.inner.env_state import get_env_state

    base = morse.make_task("hopper")
    task = with_domain_randomization(base, seed=2)
    assert task.name == f"{base.name}-dr" and task.terms == base.terms and task.oracle == base.oracle
    make = pickle.loads(cloudpickle.dumps(task.make_env))  # as AsyncVectorEnv ships env factories
    envs = [make(), task.make_env()]
    assert batched_or_none(envs) is None  # the batched stepper would bypass reset's draws
    masses = [e.reset(seed=i)[1]["domain"]["mass"] for i, e in enumerate(envs)]
    assert not np.allclose(masses[0], masses[1])  # parallel envs with distinct reset seeds differ
    assert get_env_state(envs[0]) is None  # a checkpoint restarts the episode rather than lose the model
    shaped = morse.ShapedReward(envs[0], task, task.oracle)
    shaped.reset(seed=0)
    assert set(shaped.step(np.zeros(3, dtype=np.float32))[4]["morse_terms"]) == set(task.term_names)
