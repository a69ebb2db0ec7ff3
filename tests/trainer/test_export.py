"""``morse export``: a real run's weights to a file that ``morse.load_weights`` reads and ``ShapedReward``
takes; which point is exported; ``w(s)`` as the trainer computes it; errors that name the path."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from tests.pointmass import pointmass_task

import morse
from morse.cli import main
from morse.trainer.config import TrainConfig
from morse.trainer.export import export_run
from morse.trainer.run_dir import RunDir
from morse.trainer.trainer import Trainer

SPEC = str(Path(__file__).resolve().parents[1] / "pointmass.py") + ":pointmass_task"
STEPS = 16 * 40 * 6  # 6 epochs of the point mass's 16 envs x 40 steps


def _train(out: Path, method: str = "morse", **kw) -> morse.TrainResult:
    return morse.train(
        pointmass_task(),
        method=method,
        total_steps=STEPS,
        seed=0,
        out=out,
        explore_every=2,
        eval_episodes=16,
        **kw,
    )


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "morse"
    _train(out)
    return out


@pytest.fixture
def run_copy(run_dir, tmp_path) -> Path:
    """A copy of the run that a test may alter."""
    return Path(shutil.copytree(run_dir, tmp_path / "run"))


def _perturb_delta(run: Path, seed: int = 1) -> None:
    """Give delta_psi a non-zero last layer in the checkpoint (training this short leaves it near zero), so
    that ``w(s)`` varies with the state and the comparison below tests something."""
    rd = RunDir(run)
    ckpt = rd.load_checkpoint()
    g = torch.Generator().manual_seed(seed)
    for key in ("delta.2.weight", "delta.2.bias"):
        ckpt["weights"][key] = 0.3 * torch.randn(ckpt["weights"][key].shape, generator=g)
    rd.save_checkpoint(ckpt)


def _trainer_w(run: Path, obs: np.ndarray) -> np.ndarray:
    """``w(s)`` by the trainer's own path: rebuild it from the run, load the checkpoint, normalise ``obs``."""
    trainer = Trainer(TrainConfig.from_dict(RunDir(run).read_config()), pointmass_task())
    trainer.load_state_dict(RunDir(run).load_checkpoint())
    with torch.no_grad():
        return trainer.weights(torch.as_tensor(trainer.learner.transform_obs(obs, False))).double().numpy()


def test_exported_weights_drive_shaped_reward_as_sum_of_weighted_terms(run_dir, tmp_path):
    summary = json.loads((run_dir / "summary.json").read_text())
    assert main(["export", str(run_dir), "--out", str(tmp_path / "w.json"), "--task", SPEC]) == 0
    task = pointmass_task()
    weights = morse.load_weights(tmp_path / "w.json", task)
    assert dict(weights) == pytest.approx(summary["final_weights"], abs=1e-7)
    assert weights.which == "final" and weights.task == "pointmass" and weights.bounds == (0.0, 1.0)
    assert weights.source["env_steps"] == STEPS and weights.source["seed"] == 0
    env = morse.ShapedReward(task.make_env(), task, weights)
    rng = np.random.default_rng(0)
    successes = []
    for push in (None, 1.0):  # random actions (the mass stays near 0: fails), then full push (succeeds)
        env.reset(seed=3)
        for _ in range(20):
            a = rng.uniform(-1, 1, size=1) if push is None else np.array([push])
            _, r, term, trunc, info = env.step(a.astype(np.float32))
            expected = sum(weights[n] * v for n, v in info["morse_terms"].items())
            if term or trunc:
                expected += weights["task"] * float(info["morse_success"])
                successes.append(info["morse_success"])
            assert r == pytest.approx(expected, abs=1e-9)
    assert successes == [False, True] and weights["task"] > 0  # the task component was checked both ways


def test_state_dependent_w_of_s_matches_the_trainer(run_copy):
    _perturb_delta(run_copy)
    exported, path = export_run(run_copy, task=pointmass_task())
    assert path == run_copy / "weights.json" and exported.state_dependent
    loaded = morse.load_weights(path)
    obs = np.random.default_rng(0).normal(size=(7, 2)).astype(np.float32)
    want = _trainer_w(run_copy, obs)
    got = loaded.at(obs)
    assert got.shape == (7, 3)
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert np.ptp(got, axis=0).max() > 1e-3  # w(s) does vary across these states
    assert loaded.network["obs_norm"] is not None  # PPO normalises what delta_psi reads
    # ShapedReward applies w(s_t) at each step's observation, as the trainer shapes the reward.
    task = pointmass_task()
    env = morse.ShapedReward(task.make_env(), task, loaded)
    obs, _ = env.reset(seed=3)
    names = task.weight_names
    for _ in range(20):
        w = loaded.at(np.asarray(obs, dtype=np.float32).reshape(-1))
        obs, r, term, trunc, info = env.step(np.array([1.0], dtype=np.float32))
        expected = sum(w[names.index(n)] * v for n, v in info["morse_terms"].items())
        if term or trunc:
            expected += w[0] * float(info["morse_success"])
        assert r == pytest.approx(expected, abs=1e-9)
        assert r != pytest.approx(sum(loaded[n] * v for n, v in info["morse_terms"].items()), abs=1e-6)
        if term or trunc:
            break


def test_a_relative_correction_is_exported_as_the_trainer_applies_it(tmp_path):
    run = tmp_path / "relative"
    _train(run, state_correction="relative")
    _perturb_delta(run)
    _, path = export_run(run, task=pointmass_task())
    loaded = morse.load_weights(path)
    assert loaded.network["form"] == "relative" and loaded.module().relative
    obs = np.random.default_rng(1).normal(size=(9, 2)).astype(np.float32)
    want = _trainer_w(run, obs)
    np.testing.assert_allclose(loaded.at(obs), want, atol=1e-6)
    assert np.ptp(want, axis=0).max() > 1e-3
    data = json.loads(path.read_text())
    del data["network"]["form"]  # a file from before the key existed reads as additive
    (tmp_path / "old.json").write_text(json.dumps(data))
    assert not morse.load_weights(tmp_path / "old.json").module().relative
    data["network"]["form"] = "multiplicative"
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"bad.json is a malformed .*network.form 'multiplicative'"):
        morse.load_weights(tmp_path / "bad.json")


def test_final_point_is_best_state_when_the_run_returned_to_it(run_copy):
    rd = RunDir(run_copy)
    ckpt = rd.load_checkpoint()
    ckpt["best_state"]["weights"]["coef"] = torch.tensor([0.125, 0.25, 0.5])
    rd.save_checkpoint(ckpt)
    summary = json.loads(rd.summary_file.read_text())
    summary.update(returned_to_best=True, final_weights={"task": 0.125, "forward": 0.25, "ctrl": 0.5})
    rd.write_summary(summary)
    exported, _ = export_run(run_copy, task=SPEC)
    assert dict(exported) == {"task": 0.125, "forward": 0.25, "ctrl": 0.5}
    summary["final_weights"]["ctrl"] = 0.75  # a summary.json from another run
    rd.write_summary(summary)
    with pytest.raises(ValueError, match=r"differ from summary.json's .* files are from different runs"):
        export_run(run_copy, task=SPEC)


def test_which_best_and_constant_weights_and_unfinished_runs(tmp_path, capsys):
    best, _ = export_run(_train(tmp_path / "m").run_dir, tmp_path / "b.json", which="best", task=SPEC)
    assert best.which == "best"
    const = _train(tmp_path / "c", method="constant", init_weights={"forward": 1.0})
    exported, _ = export_run(const.run_dir, task=SPEC)
    assert not exported.state_dependent and exported.network is None
    assert dict(exported) == pytest.approx({"task": 0.0, "forward": 1.0, "ctrl": 0.0})
    np.testing.assert_allclose(exported.at(np.zeros((4, 2))), np.tile([0.0, 1.0, 0.0], (4, 1)))
    grad = _train(tmp_path / "g", method="gradient")
    with pytest.raises(ValueError, match=r"has no best point \(method 'gradient'"):
        export_run(grad.run_dir, which="best", task=SPEC)
    # An unfinished run: its last checkpoint, and the command says so.
    kw = TrainConfig.task_defaults(pointmass_task().defaults)
    cfg = TrainConfig(task=SPEC, seed=0, total_steps=STEPS, eval_episodes=0, **kw)
    from morse.trainer.api import run_training

    run_training(cfg, tmp_path / "u", progress=False, stop_after_epochs=2)
    assert main(["export", str(tmp_path / "u")]) == 0  # config.json's spec rebuilds this task
    err = capsys.readouterr().err
    assert "is unfinished (no summary.json): exported its last checkpoint (epoch 2)" in err
    assert morse.load_weights(tmp_path / "u" / "weights.json").which == "checkpoint"


def test_cli_errors_name_the_path(run_dir, tmp_path, capsys):
    def error(*argv: str) -> str:
        assert main(["export", *argv]) == 2
        return capsys.readouterr().err

    missing = tmp_path / "nope"
    assert f"run directory {missing} does not exist" in error(str(missing))
    assert not missing.exists()  # looking did not create it
    (tmp_path / "empty").mkdir()
    assert "is not a run directory: config.json is missing" in error(str(tmp_path / "empty"))
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(run_dir / "config.json", bare / "config.json")
    assert f"{bare} has no checkpoint (checkpoint.pt is missing)" in error(str(bare))
    (bare / "checkpoint.pt").write_bytes(b"not a checkpoint")
    assert f"{bare / 'checkpoint.pt'} is unreadable" in error(str(bare), "--task", SPEC)
    assert "its task 'pointmass' cannot be rebuilt" in error(str(run_dir))  # registered nowhere: --task
    assert "the run's weights are ['task', 'forward', 'ctrl'], task 'cartpole-mo' has" in error(
        str(run_dir), "--task", "cartpole-mo"
    )


def test_load_weights_errors_name_the_file(run_dir, tmp_path):
    with pytest.raises(FileNotFoundError, match=r"weights file .*nope.json does not exist"):
        morse.load_weights(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match=r"bad.json is not valid JSON"):
        morse.load_weights(bad)
    bad.write_text(json.dumps({"weights": {"a": 1.0}}))
    with pytest.raises(ValueError, match=r"bad.json is not a morse weights file"):
        morse.load_weights(bad)
    _, good = export_run(run_dir, tmp_path / "good.json", task=SPEC)
    data = json.loads(good.read_text())
    data["network"]["state_dict"]["2.weight"] = [[0.0]]  # wrong shape for a 3 x 32 layer
    bad.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"bad.json is a malformed morse weights file"):
        morse.load_weights(bad)
    data = json.loads(good.read_text())
    data["version"] = 99
    bad.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"format version 99"):
        morse.load_weights(bad)
    task = pointmass_task()
    task.terms = {"forward": task.terms["forward"]}
    with pytest.raises(ValueError, match=r"names \['task', 'forward', 'ctrl'\]; task 'pointmass' has"):
        morse.load_weights(good, task)


def test_a_run_of_a_relative_file_spec_exports_from_another_directory(tmp_path, monkeypatch):
    work = tmp_path / "work"
    work.mkdir()
    shutil.copy(Path(SPEC.split(":")[0]), work / "mytask.py")
    monkeypatch.chdir(work)
    argv = ["train", "mytask.py:pointmass_task", "--method", "constant", "--steps", str(16 * 40)]
    assert main([*argv, "--out", str(tmp_path / "r"), "--no-progress", "--set", "eval_episodes=0"]) == 0
    config = json.loads((tmp_path / "r" / "config.json").read_text())
    assert config["task"] == f"{(work / 'mytask.py').resolve()}:pointmass_task"
    monkeypatch.chdir(tmp_path)  # the relative spec no longer resolves from here; the kept one does
    assert main(["export", str(tmp_path / "r"), "--out", str(tmp_path / "w.json")]) == 0
    assert set(morse.load_weights(tmp_path / "w.json")) == {"task", "forward", "ctrl"}
