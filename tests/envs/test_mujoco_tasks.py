"""The registered MuJoCo tasks: terms, levels, the success criterion, invalid levels."""

from __future__ import annotations

import numpy as np
import pytest

from morse.envs.mujoco_tasks import TABLE_THRESHOLDS, THRESHOLDS, make_success
from morse.tasks import Episode, TaskError, make_task
from morse.trainer.api import train


@pytest.mark.parametrize(
    ("name", "terms"),
    [
        ("halfcheetah", ["forward", "ctrl"]),
        ("hopper", ["survival", "forward", "ctrl"]),
        ("walker2d", ["survival", "forward", "ctrl"]),
    ],
)
def test_registered_with_levels(name, terms):
    easy, hard = make_task(name, level="easy"), make_task(name, level="hard")
    assert easy.term_names == terms and easy.bounds == (0.0, 1.0) and hard.bounds == (-1.0, 1.0)
    assert set(easy.oracle) <= set(easy.weight_names)
    assert easy.defaults["n_envs"] == 32 and easy.defaults["n_steps"] == 512


def test_unknown_level_is_refused():
    with pytest.raises(TaskError, match=r"unknown level 'medium'; valid levels: easy, hard"):
        make_task("hopper", level="medium")


def _episode(length, x_final, ctrl):
    infos = [{"x_position": 0.0}] * (length - 1) + [{"x_position": x_final}]
    return Episode(
        np.zeros((length, 11)),
        np.zeros((length, 3)),
        np.zeros(11),
        infos,
        {"ctrl": np.asarray(ctrl, dtype=float)},
        terminated=length < 100,
        truncated=length == 100,
    )


def test_success_needs_survival_distance_and_control_at_every_step():
    ok = make_success(TABLE_THRESHOLDS["hopper"])
    th = TABLE_THRESHOLDS["hopper"]
    small = np.full(100, -th.ctrl / 2)
    assert ok(_episode(100, th.x_final + 0.1, small))
    assert not ok(_episode(99, th.x_final + 0.1, small[:99]))  # fell
    assert not ok(_episode(100, th.x_final - 0.1, small))  # not far enough
    spike = small.copy()
    spike[50] = -2 * th.ctrl
    assert not ok(_episode(100, th.x_final + 0.1, spike))  # one step over the control limit
    assert set(THRESHOLDS) == set(TABLE_THRESHOLDS)


def test_hopper_steps_through_the_trainer(tmp_path):
    res = train(
        "hopper",
        method="morse",
        total_steps=2 * 4 * 64,
        seed=0,
        task_kwargs={"level": "hard"},
        n_envs=4,
        n_steps=64,
        grad_every=1,
        explore_every=1,
        eval_episodes=4,
        learner={"batch_size": 64, "n_epochs": 1},
    )
    assert set(res.weights) == {"task", "survival", "forward", "ctrl"}
    assert all(-1.0 <= v <= 1.0 for v in res.weights.values())
    assert res.env_steps == 512
