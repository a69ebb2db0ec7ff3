"""``morse bench ppo-vs-sb3 --task``: spec parsing, the shared layout, the deterministic one-episode-per-slot
evaluation, and the results file end to end at a tiny budget (schema, resume, refusal to mix budgets).
Nothing here asserts a success rate of a trained policy: that is measured by the full command."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest

from morse.benchmarks import parity_layout as pl
from morse.benchmarks import ppo_parity_runs as ppr
from morse.cli import main
from morse.tasks.task import Task, TaskError


def test_parse_task_spec():
    assert pl.parse_task_spec("pendulum-mo") == ("pendulum-mo", {})
    assert pl.parse_task_spec("hopper:level=hard") == ("hopper", {"level": "hard"})
    assert pl.parse_task_spec("a.py:fn") == ("a.py:fn", {})
    assert pl.parse_task_spec("a.py:fn:level=hard,n=3,x=1.5") == (
        "a.py:fn",
        {"level": "hard", "n": 3, "x": 1.5},
    )
    with pytest.raises(ValueError, match="'=3' is not key=value"):
        pl.parse_task_spec("hopper:=3")


def test_layout_from_task_defaults_and_overrides():
    task, _, _ = pl.resolve_task("pendulum-mo")
    lay = pl.task_layout(task)
    assert (lay["n_envs"], lay["n_steps"], lay["batch_size"], lay["lr"], lay["gamma"]) == (
        16,
        256,
        256,
        1e-3,
        0.9,
    )
    assert lay["hidden"] == [64, 64] and lay["normalize_obs"] is True and lay["gae_lambda"] == 0.95
    lay = pl.task_layout(task, pl.parse_sets(["n_envs=4", "hidden=[32,32]"]))
    assert lay["n_envs"] == 4 and lay["hidden"] == [32, 32]
    with pytest.raises(ValueError, match="--set n_env: not a layout key; valid: n_envs, n_steps"):
        pl.task_layout(task, {"n_env": 4})
    with pytest.raises(ValueError, match="expected KEY=VALUE"):
        pl.parse_sets(["lr"])
    with pytest.raises(TaskError, match="has no oracle weights"):
        pl.task_weights(pl.resolve_task("cartpole-mo")[0])


class CoinEnv(gym.Env):
    """Episode length 1 + (reset seed % 3); succeeds iff every action is 1; reward term +1 per step."""

    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.len, self.t = 1 + (seed or 0) % 3, 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(1, dtype=np.float32), 0.0, self.t >= self.len, False, {}


def coin_task() -> Task:
    return Task(
        "coin",
        CoinEnv,
        {"step": lambda o, a, n, i: 1.0},
        lambda ep: bool(np.all(ep.actions == 1)),
        defaults={"episode_steps": 3},
    )


def test_evaluation_is_one_episode_per_slot():
    """Both implementations are scored by the trainer's evaluation: exactly n episodes, one per slot."""
    import torch

    task, w = coin_task(), {"task": 10.0, "step": 1.0}
    calls: list[int] = []

    def ones(obs: torch.Tensor) -> torch.Tensor:
        calls.append(len(obs))
        return torch.ones(len(obs), dtype=torch.long)

    ev = ppr.evaluate(task, w, ones, 7, seed=0)
    assert ev["episodes"] == 7 and ev["success"] == 1.0
    assert ev["return"] == pytest.approx(ev["mean_length"] + 10.0)  # one unit per step + the task reward
    assert calls[0] == 7 and len(calls) == 3  # lengths 1..3: finished slots idle until the round ends
    zeros = ppr.evaluate(task, w, lambda o: torch.zeros(len(o), dtype=torch.long), 7, seed=0)
    assert zeros["success"] == 0.0 and zeros["return"] == pytest.approx(zeros["mean_length"])
    assert zeros["mean_length"] == ev["mean_length"]  # the same reset seeds for every policy


TINY = ["--steps", "1024", "--seeds", "0", "--eval-episodes", "2", "--set", "n_envs=2", "n_steps=256"]


def test_cli_schema_and_resume(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "parity"
    args = ["bench", "ppo-vs-sb3", "--task", "pendulum-mo", *TINY, "batch_size=128", "n_epochs=1"]
    args += ["--out", str(out), "--runs-dir", str(tmp_path / "runs")]
    assert main(args) == 0
    data = json.loads((out / "results.json").read_text())
    assert data["command"] == "morse " + " ".join(args) and data["commit"]
    (entry,) = data["tasks"]
    assert entry["task"] == "pendulum-mo" and entry["steps"] == 1024 and entry["eval_episodes"] == 2
    assert entry["weights"] == {"task": 0.0, "angle": 1.0, "velocity": 0.1, "torque": 0.001}
    assert entry["layout"]["n_envs"] == 2 and entry["layout"]["batch_size"] == 128
    for impl in ("morse_ppo", "sb3_ppo"):
        block = entry[impl]
        assert block["seeds"] == [0]
        for key in ("success", "return"):
            assert set(block[key]) >= {"mean", "ci95", "n", "values"} and block[key]["n"] == 1
            assert math.isfinite(block[key]["mean"])
        (run,) = block["runs"]
        assert run["episodes"] == 2 and run["env_steps"] == 1024 and run["commit"] and run["code_hash"]
    assert "paired_success_diff" in entry
    capsys.readouterr()
    assert main(args) == 0  # every run finished: nothing runs again
    assert "seed 0: success" not in capsys.readouterr().out
    again = json.loads((out / "results.json").read_text())
    assert again["tasks"][0]["morse_ppo"]["runs"] == entry["morse_ppo"]["runs"]
    assert main([*args[:4], "--steps", "2048", *args[6:]]) == 2  # another budget into the same file
    assert "holds task 'pendulum-mo' with steps 1024, this command has 2048" in capsys.readouterr().err
    for run in again["tasks"][0]["sb3_ppo"]["runs"]:
        run["code_hash"] = "0123456789ab"  # as if another code had made it
    (out / "results.json").write_text(json.dumps(again))
    seed1 = [*args[:6], "--seeds", "1", *args[8:], "--impls", "sb3_ppo"]
    assert main(seed1) == 2
    assert "refusing rows of mixed or unrecorded provenance" in capsys.readouterr().err
    assert main([*seed1, "--allow-mixed"]) == 0
    mixed = json.loads((out / "results.json").read_text())
    assert mixed["mixed"] and mixed["tasks"][0]["sb3_ppo"]["seeds"] == [0, 1]


def test_without_task_is_the_hopper_command(tmp_path, capsys):
    assert main(["bench", "ppo-vs-sb3", "--seeds", "0", "1", "--out", str(tmp_path / "x.json")]) == 2
    assert "without --task, --seeds is one count" in capsys.readouterr().err
    assert main(["bench", "ppo-vs-sb3", "--eval-episodes", "5", "--out", str(tmp_path / "x.json")]) == 2
    assert "--eval-episodes needs --task" in capsys.readouterr().err


def test_rsl_rl_is_a_third_reference_on_the_same_episodes(tmp_path):
    pytest.importorskip("rsl_rl")
    out = tmp_path / "parity"
    args = ["bench", "ppo-vs-sb3", "--task", "pendulum-mo", *TINY, "batch_size=128", "n_epochs=1"]
    args += ["--out", str(out), "--runs-dir", str(tmp_path / "runs"), "--impls", "morse_ppo", "rsl_rl_ppo"]
    assert main(args) == 0
    (entry,) = json.loads((out / "results.json").read_text())["tasks"]
    assert "sb3_ppo" not in entry and "success_ratio" not in entry
    (run,) = entry["rsl_rl_ppo"]["runs"]
    assert run["episodes"] == 2 and run["env_steps"] == 1024 and run["code_hash"]
    assert "paired_success_diff_rsl_rl" in entry and "success_ratio_rsl_rl" in entry


def test_an_adaptive_learning_rate_joins_the_layout_only_where_the_task_sets_it():
    from morse.benchmarks.parity_layout import learner_settings, sb3_settings, task_layout
    from morse.tasks.registry import make_task

    pendulum = task_layout(make_task("pendulum-mo"))
    assert "desired_kl" not in pendulum and "desired_kl" not in learner_settings(pendulum)
    quad = task_layout(make_task("quadcopter", level="hard"))
    assert quad["desired_kl"] == 0.01 and learner_settings(quad)["desired_kl"] == 0.01
    with pytest.raises(ValueError, match=r"desired_kl=0.01 .* SB3's PPO does not have"):
        sb3_settings(quad)
    assert task_layout(make_task("pendulum-mo"), {"desired_kl": 0.02})["desired_kl"] == 0.02
