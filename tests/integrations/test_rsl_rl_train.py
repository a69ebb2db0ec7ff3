"""``morse train SPEC --algo rsl-rl``: a morse task trained by rsl-rl's own OnPolicyRunner with MorsePPO."""

from __future__ import annotations

import json

import pytest
import torch

pytest.importorskip("rsl_rl")

from tests.bandit import bandit_task
from tests.pointmass import pointmass_task

from morse import cli
from morse.integrations.rsl_rl.task_env import TaskVecEnv
from morse.integrations.rsl_rl.train import CHECKPOINT, RUNNER_FILE, runner_config, train_rsl_rl
from morse.tasks.task import TaskError
from morse.trainer.config import TrainConfig
from morse.utils import provenance


def config(**kw) -> TrainConfig:
    base = {"task": "pointmass", "algo": "ppo", "n_envs": 16, "n_steps": 40, "eval_episodes": 16, "seed": 0}
    return TrainConfig(**{**base, **kw})


def rows(path) -> list[dict]:
    return [
        {k: v for k, v in json.loads(line).items() if k != "epoch_s"}
        for line in (path / "metrics.jsonl").read_text().splitlines()
    ]


def test_the_oracle_trained_by_rsl_rl_succeeds(tmp_path):
    summary = train_rsl_rl(config(method="oracle", total_steps=640 * 30), tmp_path, pointmass_task())
    assert summary["algo"] == "rsl-rl" and summary["env_steps"] == 640 * 30
    assert summary["final_weights"] == pytest.approx({"task": 0.0, "forward": 1.0, "ctrl": 0.02})
    assert summary["success_rate"] > 0.9  # deterministic policy, 16 fresh episodes
    assert len(rows(tmp_path)) == 30 and rows(tmp_path)[-1]["success_rate"] > 0.5
    for name in ("config.json", "summary.json", RUNNER_FILE, CHECKPOINT):
        assert (tmp_path / name).is_file()


def test_the_runner_config_carries_the_tasks_ppo_settings_and_the_outer_loop():
    learner = {"lr": 5e-4, "desired_kl": 0.02}
    cfg = config(method="morse", total_steps=640 * 5, explore_every=7, learner=learner)
    rc = runner_config(cfg, pointmass_task())
    alg = rc["algorithm"]
    assert alg["class_name"] == "morse.integrations.rsl_rl:MorsePPO"
    assert (alg["learning_rate"], alg["schedule"], alg["desired_kl"]) == (5e-4, "adaptive", 0.02)
    assert rc["num_steps_per_env"] == 40 and rc["max_iterations"] == 5
    assert alg["num_mini_batches"] == 1  # 640 steps per iteration, minibatches of 512
    assert alg["morse"]["explore_every"] == 7 and alg["morse"]["bounds"] == [0.0, 1.0]


def test_an_interrupted_run_resumes_to_the_uninterrupted_rows(tmp_path):
    cfg = config(method="morse", total_steps=640 * 8, explore_every=2, perf_episodes=16, checkpoint_every=3)
    train_rsl_rl(cfg, tmp_path / "whole", pointmass_task())
    assert train_rsl_rl(cfg, tmp_path / "cut", pointmass_task(), stop_after_iterations=4) == {}
    assert len(rows(tmp_path / "cut")) == 4
    train_rsl_rl(cfg, tmp_path / "cut", pointmass_task(), resume=True)
    whole, cut = rows(tmp_path / "whole"), rows(tmp_path / "cut")
    assert any(r["event"] for r in whole) and any(r["weight_updates"] for r in whole)
    assert cut == whole
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("whole", "cut"))
    assert a["final_weights"] == b["final_weights"] and a["success_rate"] == b["success_rate"]


def test_resume_refuses_a_checkpoint_of_other_code(tmp_path, monkeypatch):
    cfg = config(method="gradient", total_steps=640 * 4, checkpoint_every=1)
    train_rsl_rl(cfg, tmp_path, pointmass_task(), stop_after_iterations=1)
    real = provenance.current
    monkeypatch.setattr(provenance, "current", lambda: {**real(), "code_hash": "0" * 12})
    with pytest.raises(ValueError, match=r"written by code .* resume with the code that made it"):
        train_rsl_rl(cfg, tmp_path, pointmass_task(), resume=True)


def test_the_command_line_trains_and_resumes_an_rsl_rl_run(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", "pendulum-mo", "--algo", "rsl-rl", "--method", "gradient", "--steps", "8192"]
    assert cli.main([*argv, "--out", str(out), "--set", "eval_episodes=4"]) == 0
    assert "success rate (4 fresh episodes)" in capsys.readouterr().out
    saved = json.loads((out / "config.json").read_text())
    assert saved["algo"] == "ppo" and (out / RUNNER_FILE).is_file()
    assert cli.main(["train", "--resume", str(out)]) == 0  # finished: nothing left but the summary
    assert len(rows(out)) == 2


def test_a_discrete_task_is_refused_by_name():
    with pytest.raises(TaskError, match="'bandit': --algo rsl-rl needs continuous"):
        TaskVecEnv(bandit_task(), 4, 0)


def test_the_task_env_reports_success_on_the_step_that_ends_an_episode():
    env = TaskVecEnv(pointmass_task(), 4, 0)
    assert env.reward_term_names == ("task", "forward", "ctrl")
    for t in range(20):
        _, rewards, dones, extras = env.step(torch.ones(4, 1))
        comps = extras["reward_terms"]
        assert comps.shape == (4, 3) and rewards.shape == (4,)
        assert bool(dones.all()) == (t == 19)
        assert bool((comps[:, 0] == 1.0).all()) == (t == 19)  # x > 0.8 after 20 full pushes
    assert bool(extras["time_outs"].all()) and env.take_ended() == [True] * 4
    env.close()


def test_a_run_of_our_ppo_is_not_resumed_as_an_rsl_rl_run(tmp_path):
    from morse.trainer.api import run_training

    cfg = config(method="constant", total_steps=640 * 2, init_weights={"forward": 1.0})
    run_training(cfg, tmp_path, task=pointmass_task(), progress=False)
    before = (tmp_path / "metrics.jsonl").read_text()
    with pytest.raises(ValueError, match="a run of --algo ppo, not of --algo rsl-rl"):
        train_rsl_rl(cfg, tmp_path, pointmass_task(), resume=True)
    assert (tmp_path / "metrics.jsonl").read_text() == before and not (tmp_path / RUNNER_FILE).exists()
