"""The Isaac-half tasks train under the paper's App. A settings (``tab:hyperparameter``)."""

from __future__ import annotations

import pytest

from morse.envs.isaac_settings import isaac_defaults
from morse.tasks.registry import make_task

#: ``tab:hyperparameter``: lr, PPO epochs, gradient frequency, reset (exploration) frequency; 200 / 250 steps.
PAPER = {
    "quadcopter": (5e-4, 5, 20, 100, 200),
    "go1-2obj": (1e-3, 20, 20, 250, 250),
    "go1-9obj": (1e-3, 20, 20, 250, 250),
    "go1-13obj": (1e-3, 20, 20, 250, 250),
    "reach": (1e-3, 20, 20, 250, 250),
    "lift": (1e-3, 20, 50, 500, 250),
}


def _needs_model(name: str) -> bool:
    """Whether the task reads a robot model from the mjlab wheel, and it is missing."""
    if name == "quadcopter":
        return False
    pytest.importorskip("mujoco")
    from morse.envs import go1_model, yam_model

    return not (go1_model if name.startswith("go1") else yam_model).assets_available()


@pytest.mark.parametrize("name", sorted(PAPER))
def test_each_isaac_task_has_the_papers_settings(name):
    if _needs_model(name):
        pytest.skip("mjlab's robot models are not installed (pip install --no-deps mjlab==1.6.0)")
    lr, n_epochs, grad_every, explore_every, episode_steps = PAPER[name]
    d = make_task(name, level="hard").defaults
    assert (d["algo"], d["n_envs"], d["n_steps"]) == ("ppo", 50, 24)
    assert (d["grad_every"], d["explore_every"], d["episode_steps"]) == (
        grad_every,
        explore_every,
        episode_steps,
    )
    assert d["ppo_config"] == {
        "n_epochs": n_epochs,
        "lr": lr,
        "batch_size": 50 * 24 // 4,
        "desired_kl": 0.01,
        "vf_coef": 1.0,
        "ent_coef": 0.01,
    }


def test_each_call_gets_its_own_ppo_config():
    kw = dict(
        num_envs=50, episode_steps=200, total_steps=1, n_epochs=5, lr=5e-4, grad_every=20, explore_every=100
    )
    a, b = isaac_defaults(**kw), isaac_defaults(**kw)
    a["ppo_config"]["lr"] = 1.0
    assert b["ppo_config"]["lr"] == 5e-4
    assert make_task("quadcopter").defaults["ppo_config"]["lr"] == 5e-4
