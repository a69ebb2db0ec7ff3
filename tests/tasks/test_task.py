"""Task API: validation of definitions and of the values they produce, with errors naming the culprit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tests.bandit import BanditEnv, bandit_task

from morse.inner.runner import TaskRunner
from morse.tasks import TaskError, make_task, registered


def _collect(task, steps=4):
    runner = TaskRunner(task, 2, seed=0)
    import torch

    return runner.collect(
        lambda obs: (torch.zeros(obs.shape[0], dtype=torch.long), torch.zeros(obs.shape[0])), steps, 0
    )


def test_weight_names_and_reward_components(bandit):
    assert bandit.weight_names == ["task", "a", "b"]
    batch, records = _collect(bandit)
    assert batch.rewards.shape == (4, 2, 3)  # [T, N, K]: every component kept
    # action 0 -> term a = 1, term b = 0, not a success (arm 2)
    assert (
        batch.rewards[..., 1].eq(1).all()
        and batch.rewards[..., 2].eq(0).all()
        and batch.rewards[..., 0].eq(0).all()
    )
    assert len(records) == 8 and not any(r.success for r in records)


def test_success_sets_task_component_on_last_step():
    task = bandit_task(success=lambda ep: int(ep.actions[-1]) == 0)
    batch, records = _collect(task)
    assert batch.rewards[..., 0].eq(1).all() and all(r.success for r in records)


@pytest.mark.parametrize(
    ("term", "match"),
    [
        (lambda o, a, n, i: math.nan, r"term 'bad' returned nan at env 0, step 0"),
        (lambda o, a, n, i: math.inf, r"term 'bad' returned inf"),
        (lambda o, a, n, i: [1.0, 2.0], r"term 'bad' returned a non-scalar"),
        (lambda o, a, n, i: 1 / 0, r"term 'bad' raised ZeroDivisionError"),
        ("no_such_key", r"term 'bad': info key 'no_such_key' missing at env 0, step 0"),
    ],
)
def test_bad_terms_name_term_and_step(term, match):
    task = bandit_task(terms={"a": lambda o, a, n, i: 0.0, "bad": term}, oracle=None)
    with pytest.raises(TaskError, match=match):
        _collect(task)


class PaidBandit(BanditEnv):
    """The bandit with an env reward of its own: ``2.5 + arm``."""

    def step(self, action):
        obs, _, terminated, truncated, info = super().step(action)
        return obs, 2.5 + int(action), terminated, truncated, info


class VectorRewardBandit(BanditEnv):
    """The bandit with a vector reward (as MO-Gymnasium's envs return)."""

    def step(self, action):
        obs, _, terminated, truncated, info = super().step(action)
        return obs, np.array([1.0, 2.0]), terminated, truncated, info


def test_an_env_reward_term_reads_the_env_reward():
    import morse

    task = bandit_task(
        make_env=PaidBandit, terms={"a": lambda o, a, n, i: 0.0, "env": morse.ENV_REWARD}, oracle=None
    )
    batch, _ = _collect(task)
    # action 0 everywhere: the env pays 2.5, and the term is that reward, not an info key
    assert batch.rewards[..., 2].eq(2.5).all()
    vector = bandit_task(make_env=VectorRewardBandit, terms={"env": morse.ENV_REWARD}, oracle=None)
    with pytest.raises(TaskError, match=r"term 'env' returned a non-scalar"):
        _collect(vector)


def test_success_raising_names_episode():
    def boom(ep):
        raise RuntimeError("nope")

    with pytest.raises(
        TaskError, match=r"success function of task 'bandit' raised RuntimeError: nope on episode 0"
    ):
        _collect(bandit_task(success=boom))


def test_definition_errors():
    with pytest.raises(TaskError, match=r"oracle names \['nope'\] are not terms"):
        bandit_task(oracle={"nope": 1.0})
    with pytest.raises(TaskError, match=r"bounds must satisfy lo < hi"):
        bandit_task(bounds=(1.0, 1.0))
    with pytest.raises(TaskError, match=r"'task' is reserved"):
        bandit_task(terms={"task": "b"}, oracle=None)
    with pytest.raises(TaskError, match=r"term 'x' must be a callable or an info key"):
        bandit_task(terms={"x": 3}, oracle=None)


def test_unsupported_spaces_are_refused():
    import gymnasium as gym

    class DictObs(BanditEnv):
        observation_space = gym.spaces.Dict({"x": gym.spaces.Box(0, 1, (1,))})

    with pytest.raises(TaskError, match=r"observation space .* is not a Box"):
        TaskRunner(bandit_task(make_env=DictObs), 1, 0)


def test_non_finite_observation_names_env_and_step():
    class NanEnv(BanditEnv):
        def step(self, action):
            _, r, te, tr, info = super().step(action)
            return np.full(1, np.nan, dtype=np.float32), r, te, tr, info

    with pytest.raises(TaskError, match=r"non-finite observation from env 0 at step 0"):
        _collect(bandit_task(make_env=NanEnv))


def test_weight_vector_checks_names_and_bounds(bandit):
    np.testing.assert_allclose(bandit.weight_vector({"a": 0.5}), [0.0, 0.5, 0.0])
    with pytest.raises(TaskError, match=r"unknown names \['zzz'\]"):
        bandit.weight_vector({"zzz": 1.0})
    with pytest.raises(TaskError, match=r"\['a'\] outside the task's bounds"):
        bandit.weight_vector({"a": 2.0})


def test_registry_and_file_specs(tmp_path):
    assert "cartpole-mo" in registered()
    assert make_task("cartpole-mo").weight_names == ["task", "survival", "position", "interference"]
    with pytest.raises(TaskError, match=r"unknown task 'nope'; registered: .*cartpole-mo"):
        make_task("nope")
    f = tmp_path / "mytask.py"
    f.write_text(
        "from morse.envs.cartpole_mo import cartpole_mo_task\ndef build():\n    return cartpole_mo_task()\n"
    )
    assert make_task(f"{f}:build").name == "cartpole-mo"
    with pytest.raises(TaskError, match=r"has no function 'missing'"):
        make_task(f"{f}:missing")
    with pytest.raises(TaskError, match=r"does not exist"):
        make_task(f"{tmp_path / 'nope.py'}:build")


def test_a_file_spec_is_kept_with_its_absolute_path(tmp_path, monkeypatch):
    from morse.tasks.registry import portable_spec

    (tmp_path / "mytask.py").write_text("def build():\n    pass\n")
    monkeypatch.chdir(tmp_path)
    assert portable_spec("mytask.py:build") == f"{tmp_path.resolve() / 'mytask.py'}:build"
    assert portable_spec("cartpole-mo") == "cartpole-mo"  # names and prefixes stay as given
    assert portable_spec("mjlab:Mjlab-Velocity-Flat-Unitree-Go1") == "mjlab:Mjlab-Velocity-Flat-Unitree-Go1"
    assert portable_spec("absent.py:build") == "absent.py:build"  # make_task names the missing file


def test_shipped_tasks_resolve_lazily_and_a_missing_extra_names_task_module_and_extra(monkeypatch):
    import importlib
    import sys

    from morse.tasks import registry

    assert {"hopper", "walker2d", "halfcheetah", "pendulum-mo"} <= set(registered())
    assert make_task("hopper", level="hard").name == "hopper-hard"
    real = importlib.import_module

    def no_mujoco(name, *args):
        if name == "morse.envs.mujoco_tasks":
            raise ModuleNotFoundError("No module named 'mujoco'", name="mujoco")
        return real(name, *args)

    monkeypatch.setattr(registry.importlib, "import_module", no_mujoco)
    with pytest.raises(
        TaskError, match=r"task 'walker2d' needs the 'mujoco' extra \(missing module 'mujoco'\)"
    ):
        make_task("walker2d")
    assert "morse.tasks.registry" in sys.modules


def test_env_modules_never_import_the_registry():
    """Layering: envs build on Task; the registry names them as entry points, not the other way round."""
    import ast
    from pathlib import Path

    import morse.envs

    def imports_registry(source: str) -> bool:
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.Import):
                if any(a.name.startswith("morse.tasks.registry") for a in node.names):
                    return True
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                if node.module.startswith("morse.tasks.registry") or (
                    node.module == "morse.tasks" and any(a.name == "registry" for a in node.names)
                ):
                    return True
        return False

    for f in Path(morse.envs.__file__).parent.glob("*.py"):
        assert not imports_registry(f.read_text()), f"{f.name} imports the task registry"
    assert imports_registry("from morse.tasks import registry")
    assert imports_registry("def f():\n    import morse.tasks.registry as r")
    assert not imports_registry('"""Named by morse.tasks.registry."""')


def test_a_prefix_spec_resolves_through_its_entry_point(monkeypatch):
    from morse.tasks import registry

    made = []

    class EntryPoint:
        def load(self):
            return lambda rest, **kw: (made.append((rest, kw)), registry.make_task("cartpole-mo"))[1]

    monkeypatch.setattr(registry, "prefixes", lambda: {"fake": EntryPoint()})
    task = registry.make_task("fake:Some-Task-Id", level="hard")
    assert task.name == "cartpole-mo" and made == [("Some-Task-Id", {"level": "hard"})]
    with pytest.raises(TaskError, match=r"unknown task 'nope:x'.*'fake:\.\.\.'"):
        registry.make_task("nope:x")


def test_the_mjlab_prefix_is_declared():
    from morse.tasks import registry

    ep = registry.prefixes().get("mjlab")
    if ep is None:
        pytest.skip("morse-rl's entry points are not installed (pip install -e . registers them)")
    assert ep.value == "morse.integrations.mjlab:task"
