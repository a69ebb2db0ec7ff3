"""``morse.Task.from_mo_gymnasium``: the vector reward's components become the terms, step for step; the
shared healthy / contact / control amounts of the MuJoCo envs are split off; names and errors."""

from __future__ import annotations

import importlib.util
import pickle
import sys

import gymnasium as gym
import numpy as np
import pytest

import morse
from morse.tasks.mo_gymnasium import INFO_PREFIX
from morse.tasks.task import TaskError, evaluate_term

mo_gym = pytest.importorskip("mo_gymnasium")
needs_mujoco = pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="needs the mujoco extra")


def _always(ep: morse.Episode) -> bool:
    return True


class TinyMOEnv(gym.Env):
    """A 3-step MO env with ``reward_names``: reward ``(a, -a, 1)`` for the action ``a`` in {0, 1}."""

    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)
    reward_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    reward_names = ("go", "stay", "alive")

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        a = float(action)
        vec = np.array([a, -a, 1.0], dtype=np.float32)
        return np.full(1, a, dtype=np.float32), vec, False, self.t >= 3, {}


class UnnamedMOEnv(TinyMOEnv):
    reward_names = None


gym.register("morse-test/TinyMO-v0", entry_point=TinyMOEnv)
gym.register("morse-test/UnnamedMO-v0", entry_point=UnnamedMOEnv)


def _rollout_terms(task: morse.Task, env_id: str, n: int, seed: int = 0, **make_kwargs):
    """Step ``task.make_env()`` and a bare ``mo_gymnasium.make(env_id)`` side by side with the same seeds
    and actions; yields (term values as the runner evaluates them, the bare env's vector, info)."""
    env, bare = task.make_env(), mo_gym.make(env_id, **make_kwargs)
    obs, _ = env.reset(seed=seed)
    bare.reset(seed=seed)
    env.action_space.seed(seed)
    for t in range(n):
        action = env.action_space.sample()
        nxt, _, term, trunc, info = env.step(action)
        _, vec, *_ = bare.step(action)
        flat = np.asarray(obs, dtype=np.float32).reshape(-1)
        nflat = np.asarray(nxt, dtype=np.float32).reshape(-1)
        values = {
            n_: evaluate_term(n_, spec, flat, action, nflat, info, f"step {t}")
            for n_, spec in task.terms.items()
        }
        yield values, np.asarray(vec, dtype=np.float64), info
        obs = nxt
        if term or trunc:
            obs, _ = env.reset(seed=seed + t + 1)
            bare.reset(seed=seed + t + 1)


def test_keep_terms_equal_the_vector_components_step_for_step():
    task = morse.Task.from_mo_gymnasium("mo-mountaincar-v0", _always, bonus="keep")
    assert task.term_names == ["time", "reverse", "forward"]
    assert task.weight_names == ["task", "time", "reverse", "forward"]
    seen = np.zeros(3)
    for values, vec, info in _rollout_terms(task, "mo-mountaincar-v0", 60):
        assert [values[n] for n in task.term_names] == vec.tolist()  # exact: float32 -> float
        assert info["mo_reward"].tolist() == vec.tolist()
        seen += vec != 0
    assert (seen > 0).all()  # every component was non-zero somewhere: the check compared something


@needs_mujoco
def test_hopper_split_removes_the_healthy_bonus_from_every_component():
    task = morse.Task.from_mo_gymnasium("mo-hopper-v5", _always)
    assert task.term_names == ["forward", "height", "ctrl", "healthy"]
    ctrl_w = task.make_env().unwrapped._ctrl_cost_weight
    healthy = []
    for values, vec, info in _rollout_terms(task, "mo-hopper-v5", 40):
        # Hopper's own objectives (its docs: x-velocity, 10 * z offset, -sum a^2), to float32 precision.
        assert values["forward"] == pytest.approx(info["x_velocity"], abs=1e-5)
        assert values["height"] == pytest.approx(10 * info["z_distance_from_origin"], abs=1e-5)
        assert values["ctrl"] == pytest.approx(info["reward_ctrl"] / ctrl_w, abs=1e-5)
        assert values["healthy"] == info["reward_survive"]  # 1 while healthy, 0 on the step it falls
        healthy.append(values["healthy"])
        recon = [values[n] + values["healthy"] for n in ("forward", "height", "ctrl")]
        assert recon == pytest.approx(vec.tolist(), abs=1e-5)  # component + shared bonus = the env's vector
    assert set(healthy) == {0.0, 1.0}  # random actions fall within 40 steps: both cases were checked


@needs_mujoco
def test_hopper_keep_leaves_the_bonus_in_each_component():
    task = morse.Task.from_mo_gymnasium("mo-hopper-v5", _always, bonus="keep")
    assert task.term_names == ["forward", "height", "ctrl"]
    for values, vec, info in _rollout_terms(task, "mo-hopper-v5", 10):
        assert [values[n] for n in task.term_names] == vec.tolist()
        assert values["forward"] == pytest.approx(info["x_velocity"] + 1.0, abs=1e-5)


@needs_mujoco
@pytest.mark.parametrize(
    ("env_id", "terms", "shared"),
    [
        ("mo-hopper-2obj-v5", ["forward", "height", "healthy", "ctrl"], ["healthy", "ctrl"]),
        ("mo-walker2d-v5", ["forward", "ctrl", "healthy"], ["healthy"]),
        ("mo-ant-v5", ["x_velocity", "y_velocity", "ctrl", "healthy", "contact"], ["healthy", "contact"]),
        ("mo-halfcheetah-v5", ["forward", "ctrl"], []),
    ],
)
def test_shared_amounts_of_each_mujoco_env_add_back_to_the_vector(env_id, terms, shared):
    task = morse.Task.from_mo_gymnasium(env_id, _always)
    assert task.term_names == terms
    comps = [n for n in terms if n not in shared]
    for values, vec, info in _rollout_terms(task, env_id, 15):
        bonus = sum(values[n] for n in shared)
        assert [values[n] + bonus for n in comps] == pytest.approx(vec.tolist(), abs=1e-4)
        if "contact" in shared:
            assert values["contact"] == info["reward_contact"]
        if "ctrl" in shared:
            assert values["ctrl"] == info["reward_ctrl"]


def test_names_from_the_env_attribute_table_fallback_and_override():
    assert morse.Task.from_mo_gymnasium("morse-test/TinyMO-v0", _always).term_names == ["go", "stay", "alive"]
    assert morse.Task.from_mo_gymnasium("morse-test/UnnamedMO-v0", _always).term_names == ["r0", "r1", "r2"]
    task = morse.Task.from_mo_gymnasium("deep-sea-treasure-v0", _always, names=["gold", "clock"])
    assert task.term_names == ["gold", "clock"]
    assert task.terms["gold"] == INFO_PREFIX + "gold"
    # the table follows the env's flags: this variant drops the move penalties and adds speed
    timespeed = morse.Task.from_mo_gymnasium("mo-mountaincar-timespeed-v0", _always)
    assert timespeed.term_names == ["time", "speed"]


def test_make_kwargs_time_limit_and_oracle_reach_the_env_and_task():
    task = morse.Task.from_mo_gymnasium(
        "mo-mountaincar-v0", _always, max_episode_steps=7, oracle={"time": 1.0}, add_speed_objective=True
    )
    assert task.term_names == ["time", "reverse", "forward", "speed"]
    assert task.oracle == {"time": 1.0}
    env = task.make_env()
    env.reset(seed=0)
    steps = [env.step(1) for _ in range(7)]
    assert steps[-1][3] and not any(s[3] for s in steps[:-1])  # truncated at exactly 7 steps


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"env_id": "mo-nosuchenv-v0"}, r"cannot make env 'mo-nosuchenv-v0'"),
        ({"env_id": "CartPole-v1"}, r"'CartPole-v1' has no reward_space: it is not a multi-objective env"),
        ({"names": ["a", "b"]}, r"'mo-mountaincar-v0' has 3 reward components, but 2 names were given"),
        ({"names": ["a", "a", "b"]}, r"names \['a'\] of 'mo-mountaincar-v0' are repeated"),
        ({"names": ["task", "a", "b"]}, r"invalid component names \['task'\]"),
        ({"names": "abc"}, r"names must be a sequence of 3 strings"),
        ({"bonus": "drop"}, r"bonus must be one of \('split', 'keep'\), got 'drop'"),
        ({"max_episode_steps": 0}, r"max_episode_steps must be >= 1, got 0"),
        ({"oracle": {"speed": 1.0}}, r"oracle names \['speed'\] are not terms"),
        ({"colour": "red"}, r"'mo-mountaincar-v0' rejected the arguments \['colour'\]"),
    ],
)
def test_bad_input_names_the_culprit(kwargs, match):
    kwargs = {"env_id": "mo-mountaincar-v0", "success": _always, **kwargs}
    with pytest.raises(TaskError, match=match):
        morse.Task.from_mo_gymnasium(**kwargs)


@needs_mujoco
def test_names_clashing_with_split_terms_are_refused():
    with pytest.raises(TaskError, match=r"clash with the split shared terms \['healthy'\]"):
        morse.Task.from_mo_gymnasium("mo-hopper-v5", _always, names=["healthy", "b", "c"])
    task = morse.Task.from_mo_gymnasium("mo-hopper-v5", _always, names=["healthy", "b", "c"], bonus="keep")
    assert task.term_names == ["healthy", "b", "c"]


def test_missing_mo_gymnasium_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "mo_gymnasium", None)  # makes `import mo_gymnasium` fail
    with pytest.raises(ImportError, match=r"pip install 'morse-rl\[mo\]'"):
        morse.Task.from_mo_gymnasium("mo-mountaincar-v0", _always)


def test_wrong_reward_size_at_step_names_the_env():
    from morse.tasks.mo_gymnasium import VectorRewardInfo

    env = VectorRewardInfo(mo_gym.make("morse-test/TinyMO-v0"), ["a", "b"])
    env.reset(seed=0)
    with pytest.raises(TaskError, match=r"morse-test/TinyMO-v0: step returned a reward of shape \(3,\)"):
        env.step(0)


@needs_mujoco
def test_make_env_pickles_and_is_not_batched_past_the_wrapper():
    from morse.envs.batched_mujoco import batched_or_none

    task = morse.Task.from_mo_gymnasium("mo-hopper-v5", _always)
    env = pickle.loads(pickle.dumps(task.make_env))()
    # The runner's batched MuJoCo stepper would skip the MO env's step (and the vector): it must not apply.
    assert batched_or_none([env, task.make_env()]) is None


def test_shaped_reward_is_the_weighted_components():
    task = morse.Task.from_mo_gymnasium("morse-test/TinyMO-v0", _always)
    weights = {"task": 0.5, "go": 0.25, "stay": 0.125, "alive": 1.0}
    env = morse.ShapedReward(task.make_env(), task, weights)
    env.reset(seed=0)
    rewards = [env.step(a)[1] for a in (1, 0, 1)]
    # (go, stay, alive) = (a, -a, 1); the last step ends a successful episode: + w_task
    assert rewards == pytest.approx([0.25 - 0.125 + 1.0, 1.0, 0.25 - 0.125 + 1.0 + 0.5])


def _found_treasure(ep: morse.Episode) -> bool:
    return bool(ep.terms["treasure"].sum() > 0)


def test_training_smoke_on_deep_sea_treasure(tmp_path):
    task = morse.Task.from_mo_gymnasium("deep-sea-treasure-v0", _found_treasure, max_episode_steps=50)
    res = morse.train(
        task,
        algo="ppo",
        total_steps=4 * 128 * 6,
        seed=0,
        out=tmp_path / "run",
        n_envs=4,
        n_steps=128,
        explore_every=2,
        eval_episodes=8,
    )
    assert len(res.history) == 6 and res.env_steps == 4 * 128 * 6
    assert set(res.weights) == {"task", "treasure", "time"}
    assert all(set(row["terms"]) == {"treasure", "time"} for row in res.history)
    times = [row["terms"]["time"] for row in res.history if row["terms"]["time"] is not None]
    assert times and all(t < 0 for t in times)  # the time penalty reached the trainer as a term
    assert 0.0 <= res.success_rate <= 1.0
    assert (tmp_path / "run" / "summary.json").is_file()


def test_resume_restarts_the_episodes_in_progress_rather_than_continuing_a_fresh_env(tmp_path):
    from morse.inner.env_state import get_env_state
    from morse.trainer.api import run_training
    from morse.trainer.config import TrainConfig

    task = morse.Task.from_mo_gymnasium("mo-mountaincar-v0", _always, max_episode_steps=50)
    env = task.make_env()
    env.reset(seed=0)
    env.step(2)
    # Pickled, MO-Gymnasium's EzPickle env would come back fresh (no mid-episode state): not saved at all.
    assert get_env_state(env) is None
    cfg = TrainConfig(
        task="mo-mountaincar-v0", algo="ppo", n_envs=2, n_steps=64, total_steps=2 * 64 * 3, eval_episodes=0
    )
    run_training(cfg, tmp_path, task=task, progress=False, stop_after_epochs=1)
    with pytest.warns(RuntimeWarning, match="episodes in progress at epoch 1 restart from fresh resets"):
        res = run_training(cfg, tmp_path, task=task, resume=True, progress=False)
    assert res.env_steps == 2 * 64 * 3 and res.history[1].get("episodes_restarted") is True
