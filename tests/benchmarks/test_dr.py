"""``morse experiment dr``: stage 2 under domain randomisation with the Oracle's or the stage-1 MORSE run's
weights, at a tiny budget on hopper-hard (two 256-step stage-1 MORSE runs; stage 2 of 256 SB3 steps).

Checked: the results file and table (both sources, paired by seed, provenance of both stages), that the
exported weights (state-dependent ``w(s)`` included) are what ShapedReward gets, that the randomised
evaluation randomises and the nominal one does not, resume from a checkpoint after an interruption, finished
rows skipped, and bad inputs refused naming the path. Nothing here asserts a success rate."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from morse.benchmarks import dr, dr_stage2
from morse.envs.domain_randomization import DomainRandomization
from morse.utils import provenance
from morse.weights.exported import ExportedWeights, load_weights

pytest.importorskip("mujoco")
pytest.importorskip("stable_baselines3")

TINY = ["--steps", "256", "--eval-episodes", "3", "--checkpoint-every", "128", "--workers", "1"]
TINY += ["--set", "n_envs=2", "n_steps=64", "batch_size=64", "n_epochs=1"]
CLEAN = "0" * 40


@pytest.fixture(scope="module")
def stage1(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two finished MORSE runs of hopper-hard (seeds 0 and 1) with state-dependent weights, made at a clean
    commit (the command refuses stage-1 runs of uncommitted code)."""
    from morse.trainer.api import run_training
    from morse.trainer.config import TrainConfig

    root = tmp_path_factory.mktemp("stage1")
    dirs = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(provenance, "git_commit", lambda *a, **k: CLEAN)
        for seed in (0, 1):
            cfg = TrainConfig(
                task="hopper",
                task_kwargs={"level": "hard"},
                method="morse",
                algo="ppo",
                seed=seed,
                total_steps=256,
                n_envs=2,
                n_steps=64,
                grad_every=1,
                explore_every=2,
                eval_episodes=2,
                perf_episodes=2,
                learner={"n_epochs": 1, "batch_size": 64},
            )
            dirs.append(root / f"hopper_hard_MORSE_s{seed}")
            run_training(cfg, dirs[-1], progress=False)
    return dirs


def _args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    dr.add_arguments(p)
    args = p.parse_args(argv)
    args.argv = ["experiment", "dr", *argv]
    return args


def _run(argv: list[str]) -> int:
    return dr.run(_args(argv))


def _where(tmp_path: Path) -> list[str]:
    return ["--out", str(tmp_path / "out"), "--runs-dir", str(tmp_path / "runs")]


def test_end_to_end_paired_by_seed_then_finished_rows_are_skipped(tmp_path, stage1, capsys, clean_commit):
    argv = ["--env", "hopper", "--level", "hard", "--stage1", *map(str, stage1), *TINY, *_where(tmp_path)]
    assert _run(argv) == 0
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert [r["key"] for r in data["runs"]] == [
        "hopper/hard/MORSE/s0",
        "hopper/hard/MORSE/s1",
        "hopper/hard/Oracle/s0",
        "hopper/hard/Oracle/s1",
    ]
    assert set(data["versions"]) >= {"torch", "mujoco", "gymnasium", "stable-baselines3"}
    for r in data["runs"]:
        assert "error" not in r, r.get("traceback")
        assert 0.0 <= r["success_dr"] <= 1.0 and 0.0 <= r["success_nominal"] <= 1.0
        assert r["env_steps"] == 256 and r["resumes"] == []
        assert r["commit"] == CLEAN and r["code_hash"] == provenance.code_hash()
        assert r["versions"]["stable-baselines3"] and r["command"].startswith("morse experiment dr ")
        assert r["eval"]["dr"]["episodes"] == r["eval"]["nominal"]["episodes"] == 3
        assert r["eval"]["dr"]["domain"] and r["eval"]["nominal"]["domain"] == {}
    for seed, run_dir in enumerate(stage1):  # MORSE of seed s: the exported weights of stage-1 seed s
        row = next(r for r in data["runs"] if r["key"] == f"hopper/hard/MORSE/s{seed}")
        config = json.loads((run_dir / "config.json").read_text())
        summary = json.loads((run_dir / "summary.json").read_text())
        s1 = row["stage1"]
        assert s1["run_dir"] == str(run_dir.resolve()) and s1["seed"] == seed
        assert (s1["commit"], s1["code_hash"]) == (config["commit"], config["code_hash"])
        assert row["weights"] == pytest.approx(summary["final_weights"], abs=1e-6)
        assert row["state_dependent"] is True
    oracle = next(r for r in data["runs"] if r["method"] == "Oracle")
    assert oracle["stage1"] is None and oracle["weights"] == {
        "task": 0.0,
        "survival": 1.0,
        "forward": 1.0,
        "ctrl": 0.002,
    }
    pair = next(s for s in data["summary"] if s["method"] == "MORSE - Oracle")
    assert pair["success_dr"]["seeds"] == pair["success_nominal"]["seeds"] == [0, 1]
    table = (tmp_path / "out" / "table.md").read_text()
    assert "| hopper | hard | MORSE |" in table and "| hopper | hard | Oracle |" in table
    assert "MORSE - Oracle (mean)" in table and "hopper_hard_MORSE_s1" in table

    # Again: every row is finished, nothing runs, the rows stay as they were.
    progress = tmp_path / "runs" / "dr_hopper_hard_MORSE_s0" / "progress.json"
    stamp = progress.stat().st_mtime_ns
    capsys.readouterr()
    assert _run(argv) == 0
    assert "0 runs to go (4 finished in the file)" in capsys.readouterr().out
    assert json.loads((tmp_path / "out" / "results.json").read_text())["runs"] == data["runs"]
    assert progress.stat().st_mtime_ns == stamp
    # Another budget into the same file is refused, naming the field.
    with pytest.raises(
        ValueError, match=r"finished row hopper/hard/Oracle/s0 with steps 256 \(this command: 128\)"
    ):
        _run([*argv, "--steps", "128"])


def test_seeds_pick_stage1_runs_by_their_seed(tmp_path, stage1, clean_commit):
    argv = ["--stage1", *map(str, stage1), *TINY, *_where(tmp_path)]
    _, jobs, _ = dr.plan(_args([*argv, "--seeds", "1"]))
    assert [j["key"] for j in jobs] == ["hopper/hard/Oracle/s1", "hopper/hard/MORSE/s1"]
    assert jobs[1]["stage1"]["run_dir"] == str(stage1[1].resolve())
    with pytest.raises(ValueError, match=r"no stage-1 run of seed\(s\) \[5\] among --stage1"):
        dr.plan(_args([*argv, "--seeds", "1", "5"]))
    _, jobs, _ = dr.plan(_args([*TINY, *_where(tmp_path), "--sources", "Oracle", "--seeds", "5"]))
    assert [j["key"] for j in jobs] == ["hopper/hard/Oracle/s5"]


def test_the_exported_weights_reach_shaped_reward(tmp_path, stage1, monkeypatch, clean_commit):
    """The MORSE run trains and is evaluated on the stage-1 run's exported w(s); its training envs are
    randomised, and the two evaluations are one randomised and one nominal."""
    _, jobs, _ = dr.plan(_args(["--stage1", str(stage1[0]), "--sources", "MORSE", *TINY, *_where(tmp_path)]))
    seen: list[tuple[gym.Env, object]] = []
    real = dr_stage2._shaped

    def spy(env, task, weights):
        seen.append((env, weights))
        return real(env, task, weights)

    monkeypatch.setattr(dr_stage2, "_shaped", spy)
    row = dr_stage2.run_stage2(jobs[0])
    assert "error" not in row, row.get("traceback")
    exported = load_weights(jobs[0]["stage1"]["weights_file"])
    assert exported.state_dependent and exported.source["run_dir"] == str(stage1[0].resolve())
    obs = np.random.default_rng(0).normal(size=(5, 11))
    for _, w in seen:
        assert isinstance(w, ExportedWeights) and w.state_dependent
        assert dict(w) == dict(exported)
        np.testing.assert_allclose(w.at(obs), exported.at(obs), rtol=0, atol=1e-6)
    n_envs, episodes = 2, 3
    assert len(seen) == n_envs + 2 * min(n_envs, episodes)  # training envs, then the two evaluations
    randomised = [isinstance(env, DomainRandomization) for env, _ in seen]
    assert randomised == [True] * n_envs + [True] * n_envs + [False] * n_envs


def test_exported_weights_at_is_cached_and_matches_the_module():
    """``ExportedWeights.at`` (called at every env step of a ShapedReward) builds its network once: repeated
    calls give the same ``w(s)``, that of ``exported.module()`` on the normalised, clipped observations."""
    from morse.weights.exported import network_dict
    from morse.weights.weights import RewardWeights

    torch = pytest.importorskip("torch")
    w = RewardWeights(np.array([0.1, 0.5, -0.2]), (-1.0, 1.0), obs_dim=4, state_dependent=True)
    with torch.no_grad():
        for p in w.delta.parameters():
            p.normal_()
    norm = {"mean": np.arange(4.0), "var": np.full(4, 2.0)}
    exported = ExportedWeights(
        "t", ("task", "a", "b"), w.constant(), (-1.0, 1.0), network=network_dict(w, norm, 1.5, 1e-8)
    )
    obs = np.random.default_rng(1).normal(size=(7, 4)) * 3
    first = exported.at(obs)
    np.testing.assert_array_equal(exported.at(obs), first)
    np.testing.assert_allclose(exported.at(obs[:3]), first[:3], rtol=0, atol=1e-6)  # another batch shape
    x = np.clip((obs - norm["mean"]) / np.sqrt(norm["var"] + 1e-8), -1.5, 1.5).astype(np.float32)
    with torch.no_grad():
        want = exported.module()(torch.as_tensor(x)).double().numpy()
    np.testing.assert_allclose(first, want, rtol=0, atol=1e-6)
    assert first.shape == (7, 3) and np.all(first >= -1.0) and np.all(first <= 1.0)


def test_evaluation_randomises_only_the_randomised_env():
    """Masses at the start of each evaluation episode: drawn anew (never nominal) under DR, nominal else."""
    from morse.envs.domain_randomization import with_domain_randomization
    from morse.tasks.registry import make_task

    task = make_task("hopper", level="hard")
    masses: dict[str, list[np.ndarray]] = {"dr": [], "nominal": []}

    class Record(gym.Wrapper):
        def __init__(self, env: gym.Env, where: str) -> None:
            super().__init__(env)
            self.where = where

        def reset(self, **kw):
            out = self.env.reset(**kw)
            masses[self.where].append(self.env.unwrapped.model.body_mass.copy())
            return out

    dr_task = with_domain_randomization(task, 0, mass=(0.8, 1.2), friction=None, damping=None)
    zero = lambda obs: np.zeros((len(obs), 3), dtype=np.float32)  # noqa: E731
    ev = {
        "dr": dr_stage2.evaluate(
            zero, lambda: Record(dr_task.make_env(), "dr"), task, task.oracle, 4, 10**6, 2
        ),
        "nominal": dr_stage2.evaluate(
            zero, lambda: Record(task.make_env(), "nominal"), task, task.oracle, 4, 10**6, 2
        ),
    }
    nominal = gym.make("Hopper-v5").unwrapped.model.body_mass.copy()
    assert len(masses["dr"]) == len(masses["nominal"]) == 4
    for m in masses["nominal"]:
        np.testing.assert_array_equal(m, nominal)
    for i, m in enumerate(masses["dr"]):
        assert np.all(m[1:] != nominal[1:])  # body 0 is the world (mass 0)
        np.testing.assert_array_less(m[1:], 1.2 * nominal[1:] + 1e-12)
        assert all(not np.array_equal(m, o) for o in masses["dr"][:i])
    assert set(ev["dr"]["domain"]) == {"mass"} and ev["nominal"]["domain"] == {}
    assert ev["dr"]["episodes"] == ev["nominal"]["episodes"] == 4


class Interrupted(Exception):
    pass


def test_an_interrupted_run_resumes_from_its_checkpoint(tmp_path, stage1, monkeypatch, clean_commit):
    _, jobs, _ = dr.plan(_args(["--sources", "Oracle", "--seeds", "0", *TINY, *_where(tmp_path)]))
    real = dr_stage2.save_checkpoint

    def save_then_die(model, venv, run_dir, progress):
        real(model, venv, run_dir, progress)
        raise Interrupted(f"killed after the checkpoint at {model.num_timesteps}")

    monkeypatch.setattr(dr_stage2, "save_checkpoint", save_then_die)
    row = dr_stage2.run_stage2(jobs[0])
    assert row["error"] == "Interrupted: killed after the checkpoint at 128"
    run_dir = Path(jobs[0]["run_dir"])
    assert json.loads((run_dir / "progress.json").read_text())["num_timesteps"] == 128
    monkeypatch.setattr(dr_stage2, "save_checkpoint", real)
    row = dr_stage2.run_stage2(jobs[0])
    assert "error" not in row, row.get("traceback")
    assert row["env_steps"] == 256
    assert [r["at_step"] for r in row["resumes"]] == [128] and "fresh resets" in row["resumes"][0]["note"]
    assert [c[0] for c in row["curve"]] == [128, 256]
    # A checkpoint of other settings is set aside, never reused.
    other = {**jobs[0], "settings": {**jobs[0]["settings"], "eval_episodes": 2}}
    assert dr_stage2.load_progress(run_dir, other["settings"]) is None
    assert not run_dir.exists() and (run_dir.parent / f"{run_dir.name}.stale-0" / "progress.json").is_file()


def _copy_run(src: Path, dest: Path, **config) -> Path:
    shutil.copytree(src, dest)
    data = json.loads((dest / "config.json").read_text())
    (dest / "config.json").write_text(json.dumps({**data, **config}))
    return dest


def test_bad_stage1_inputs_are_refused_naming_the_path(tmp_path, stage1, clean_commit):
    def refused(dirs: list[str], *extra: str) -> str:
        with pytest.raises((ValueError, FileNotFoundError)) as info:
            _run([*(["--stage1", *dirs] if dirs else []), *extra, *TINY, *_where(tmp_path)])
        return str(info.value)

    missing = tmp_path / "nowhere"
    assert refused([str(missing)]) == f"--stage1 {missing}: no such directory"
    (tmp_path / "empty").mkdir()
    assert f"--stage1 {tmp_path / 'empty'} is not a run directory" in refused([str(tmp_path / "empty")])
    walker = _copy_run(stage1[0], tmp_path / "walker", task="walker2d")
    msg = refused([str(walker)])
    assert f"--stage1 {walker} is a run of walker2d level hard, this experiment is hopper level hard" == msg
    easy = _copy_run(stage1[0], tmp_path / "easy", task_kwargs={"level": "easy"})
    assert f"{easy} is a run of hopper level easy" in refused([str(easy)])
    oracle = _copy_run(stage1[0], tmp_path / "oracle", method="oracle")
    assert f"--stage1 {oracle} is a 'oracle' run, not a MORSE one" == refused([str(oracle)])
    unfinished = _copy_run(stage1[0], tmp_path / "unfinished")
    (unfinished / "summary.json").unlink()
    assert f"--stage1 {unfinished} is unfinished" in refused([str(unfinished)])
    dup = _copy_run(stage1[0], tmp_path / "dup")
    assert f"--stage1 {stage1[0].resolve()} and {dup} are both runs of seed 0" == refused(
        [str(stage1[0]), str(dup)]
    )
    dirty = _copy_run(stage1[0], tmp_path / "dirty", commit="abc-dirty")
    assert f"--stage1 {dirty} was made by uncommitted code" in refused([str(dirty)])
    assert "--stage1 DIR ...: the MORSE run directories" in refused([])
    assert "mass range must satisfy 0 < lo <= hi" in refused([str(stage1[0])], "--mass", "1.2", "0.8")
    assert not (tmp_path / "out").exists()


def test_uncommitted_code_is_refused_before_anything_trains(tmp_path, stage1, monkeypatch):
    monkeypatch.setattr(provenance, "git_commit", lambda *a, **k: "f00-dirty")
    with pytest.raises(ValueError, match=r"uncommitted code \(commit f00-dirty\)"):
        _run(["--stage1", str(stage1[0]), *TINY, *_where(tmp_path)])
    assert not list((tmp_path / "runs").glob("dr_*"))
